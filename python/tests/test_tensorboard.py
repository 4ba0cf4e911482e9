"""A run folder's TensorBoard events, read by TensorBoard's own reader."""

import subprocess

import pytest

event_accumulator = pytest.importorskip(
    "tensorboard.backend.event_processing.event_accumulator",
    reason="tensorboard is not installed (pip install ./python[test])",
)


def test_a_run_folder_holds_events_tensorboard_reads(genepi_bin, tmp_path):
    out = tmp_path / "run"
    cmd = [str(genepi_bin), "train", "--agents", "3", "--seed", "2", "--no-stop", "--max-minutes", "0.1",
           "--eval-every-s", "2", "--quiet", "--out", str(out)]
    done = subprocess.run(cmd, capture_output=True, text=True, timeout=300)
    assert done.returncode == 0, done.stderr
    acc = event_accumulator.EventAccumulator(str(out), size_guidance={event_accumulator.SCALARS: 0})
    acc.Reload()
    tags = set(acc.Tags()["scalars"])
    for tag in ["losses/critic", "losses/actor", "learner/steps_per_second", "actors/decisions_per_second",
                "replay/size", "episodes/return_mean", "eval/mean_score", "eval/worst_score", "eval/collisions"]:
        assert tag in tags, f"{tag} missing from {sorted(tags)}"
    steps = [e.step for e in acc.Scalars("losses/critic")]
    assert steps == sorted(steps) and steps[-1] > 0, steps
    rate = [e.value for e in acc.Scalars("learner/steps_per_second")]
    assert max(rate) > 0
    # Each evaluation round is in metrics.csv and in the events, with the same mean score.
    rows = (out / "metrics.csv").read_text().splitlines()
    header = rows[0].split(",")
    col = header.index("eval/mean_score")
    csv_scores = [float(r.split(",")[col]) for r in rows[1:] if r.split(",")[col]]
    tb_scores = [e.value for e in acc.Scalars("eval/mean_score")]
    assert len(tb_scores) == len(csv_scores) > 0
    assert all(abs(a - b) < 1e-3 for a, b in zip(tb_scores, csv_scores)), (tb_scores, csv_scores)
