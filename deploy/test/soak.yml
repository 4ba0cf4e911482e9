# Overlay of the container soak (deploy/test/faults.py soak): the learner trains without stopping at a
# milestone for the soak's length (40 minutes at most), checkpointing every 15 s.
services:
  learner:
    command: ["learner", "--agents", "10", "--no-stop", "--max-minutes", "40", "--checkpoint-dir", "/data/checkpoints", "--auto-resume", "--checkpoint-every-s", "15", "--out", "/data/run", "--quiet"]
