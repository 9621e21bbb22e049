"""The main job: run a mission end to end (`uvla mission`), report it, benchmark it."""
