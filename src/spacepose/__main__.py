"""``python -m spacepose`` (and ``torchrun -m spacepose train ...``) runs the command line."""

from spacepose.cli import main

if __name__ == "__main__":
    raise SystemExit(main())
