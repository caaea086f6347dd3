"""``python -m jaxavoid``: the same command line as the ``jaxavoid`` console script."""

from jaxavoid.cli import main

if __name__ == "__main__":
    raise SystemExit(main())
