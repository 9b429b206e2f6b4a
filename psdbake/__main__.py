"""``python -m psdbake``."""

from psdbake.cli import main

if __name__ == "__main__":
    main()
