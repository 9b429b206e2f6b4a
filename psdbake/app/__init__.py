"""The front end: the ``psdbake`` commands and what they print, draw and write."""
