# Overlay of the container fault tests (deploy/test/faults.py): the learner stops at convergence (the
# fault tests' "the run converges") within 8 minutes, and checkpoints every 2 s so that a killed
# learner resumes close to where it was.
services:
  learner:
    command: ["learner", "--agents", "10", "--stop-on-convergence", "--max-minutes", "8", "--checkpoint-dir", "/data/checkpoints", "--auto-resume", "--checkpoint-every-s", "2", "--out", "/data/run", "--quiet"]
