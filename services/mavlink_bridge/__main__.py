from services.mavlink_bridge.service import main

if __name__ == "__main__":
    raise SystemExit(main())
