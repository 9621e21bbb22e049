"""`uvla up`: the embedded default deployment (router + every service as a local process)."""
