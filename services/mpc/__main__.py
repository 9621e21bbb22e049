"""`python -m services.mpc`: the motion controller service."""

from services.mpc.service import main

if __name__ == "__main__":
    raise SystemExit(main())
