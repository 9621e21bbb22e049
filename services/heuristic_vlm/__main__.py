from services.heuristic_vlm.service import main

if __name__ == "__main__":
    raise SystemExit(main())
