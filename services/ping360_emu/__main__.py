from services.ping360_emu.service import main

if __name__ == "__main__":
    raise SystemExit(main())
