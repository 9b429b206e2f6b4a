"""The write stage: targets, channels and helper joints into the document, the
``extras.psdbake`` metadata and its evaluator, and the bake report."""
