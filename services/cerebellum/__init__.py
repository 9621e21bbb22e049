"""The cerebellum: the vehicle-side executor brain (and the single-brain baseline)."""
