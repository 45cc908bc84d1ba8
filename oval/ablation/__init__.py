"""The judge ablation (paper: "Pseudo-label quality"), in one room: `variants.py` defines the variants, their
fingerprints and cache, judges the golden objects with one variant and builds the report; `run.py` runs the
missing variants in parallel through `oval.pipeline.execute`."""
