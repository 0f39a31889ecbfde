"""``python -m hil_runner.report RUN_DIR``."""

from .write import main

if __name__ == "__main__":
    raise SystemExit(main())
