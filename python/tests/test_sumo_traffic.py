"""genepi.sumo.traffic: SUMO's Krauss and IDM on the lanes of ``genepi traffic``, in its CSV columns, and
read back by ``genepi traffic --compare``. The SUMO runs skip, saying so, without eclipse-sumo/libsumo."""

import math
import os
import subprocess
from pathlib import Path

import pytest

from genepi.sumo import traffic

REPO = Path(__file__).resolve().parents[2]


def _sumo():
    try:
        import sumo  # noqa: F401
        import libsumo  # noqa: F401
    except ImportError:
        pytest.skip("SUMO is not installed: pip install eclipse-sumo libsumo")


def test_the_speed_profile_and_its_shift_find_a_wave_across_the_seam():
    n = 230
    profile = lambda c: [math.exp(-(((x - c) % n + n / 2) % n - n / 2) ** 2 / 200.0) for x in range(n)]  # noqa: E731
    s = traffic.best_shift(profile(5.0), profile(-20.0), 60)
    assert abs(s + 25.0) < 0.3
    assert traffic.best_shift([0.0] * n, [0.0] * n, 60) is None
    # Two vehicles on a 10 m ring: the profile is linear between them, across the seam, mean removed.
    p = traffic.speed_profile([(2.0, 4.0), (7.0, 6.0)], 10.0)
    assert len(p) == 10 and abs(sum(p)) < 1e-9
    assert p[4] > p[2] and p[9] < p[7]


def test_routes_space_the_vehicles_evenly_and_refuse_too_many(tmp_path):
    path = tmp_path / "r.rou.xml"
    traffic.ring_routes(230.0, 22, "krauss", 600.0, 1, path)
    text = path.read_text()
    assert text.count("<vehicle ") == 22 and 'type="krauss"' in text
    with pytest.raises(ValueError, match="do not fit"):
        traffic.ring_routes(100.0, 22, "krauss", 600.0, 1, path)


def test_krauss_and_idm_rings_in_genepis_columns(tmp_path):
    _sumo()
    out = tmp_path / "sumo"
    results = traffic.measure(["krauss", "idm"], out, quick=True, seed=3)
    header = (out / "diagram.csv").read_text().splitlines()[0]
    assert header == "driver,population,density_per_km,vehicles,flow_per_h,mean_speed,speed_spread,collisions"
    assert len(results["diagram"]) == 2 * 4 and len(results["waves"]) == 2 and len(results["string"]) == 2 * 2
    header = (out / "string.csv").read_text().splitlines()[0]
    assert header.startswith("driver,population,amplitude,frequency_hz,") and header.endswith(",ratios")
    for c in results["string"]:
        # Deterministic drivers behind a steady head hold its speed exactly; ten followers, no collision.
        assert c["undisturbed_speed_range"] < 1e-6 and len(c["ratios"]) == 10 and c["collisions"] == 0
    # At 0.1 Hz both damp a disturbance down the platoon.
    assert all(c["head_to_tail"] < 0.8 for c in results["string"] if c["frequency_hz"] == 0.1)
    for r in results["diagram"]:
        assert r["collisions"] == 0
        assert abs(r["flow_per_h"] - 3.6 * r["density_per_km"] * r["mean_speed"]) < 1e-6
    # Free flow near the limit at 10 veh/km, a slow ring at 80.
    by = {(r["driver"], r["vehicles"]): r for r in results["diagram"]}
    assert by[("sumo-krauss", 20)]["mean_speed"] > 30 and by[("sumo-krauss", 160)]["mean_speed"] < 10
    # The same seed gives the same files.
    again = tmp_path / "again"
    traffic.measure(["krauss", "idm"], again, quick=True, seed=3)
    assert (out / "diagram.csv").read_bytes() == (again / "diagram.csv").read_bytes()
    binary = Path(os.environ.get("GENEPI_BIN", REPO / "target" / "release" / "genepi"))
    if not binary.exists():
        pytest.skip(f"no genepi binary at {binary}: --compare not checked")
    done = subprocess.run([str(binary), "traffic", "--quick", "--populations", "mixed", "--compare", str(out),
                           "--out", str(tmp_path / "genepi")], capture_output=True, text=True)
    assert done.returncode == 0, done.stderr
    assert "| sumo-krauss | mixed-v* |" in done.stdout and "| sumo-idm | mixed-v* | 22 on 230 m |" in done.stdout
    assert "| sumo-krauss-sigma0 | mixed-v* |" in done.stdout
    (out / "waves.csv").write_text("driver,population\n")
    bad = subprocess.run([str(binary), "traffic", "--quick", "--compare", str(out), "--out", str(tmp_path / "g2")],
                         capture_output=True, text=True)
    assert bad.returncode != 0 and "waves.csv: expected the columns" in bad.stderr
