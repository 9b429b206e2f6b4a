"""``python -m psdbake``."""

from psdbake.app.cli import main

if __name__ == "__main__":
    main()
