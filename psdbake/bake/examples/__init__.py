"""The examples stage: example poses and their sculpts pulled back to bind-space
correctives, and the checks over the examples together."""
