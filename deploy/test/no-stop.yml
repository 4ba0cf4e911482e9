# Overlay of the container fault tests (deploy/test/faults.py): the learner trains through a sequence
# of faults without stopping at a milestone (10 minutes at most).
services:
  learner:
    command: ["learner", "--agents", "10", "--no-stop", "--max-minutes", "10", "--checkpoint-dir", "/data/checkpoints", "--auto-resume", "--checkpoint-every-s", "5", "--out", "/data/run", "--quiet"]
