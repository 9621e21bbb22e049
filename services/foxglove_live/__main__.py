"""`python -m services.foxglove_live`: the Foxglove live view."""

from services.foxglove_live.service import main

if __name__ == "__main__":
    raise SystemExit(main())
