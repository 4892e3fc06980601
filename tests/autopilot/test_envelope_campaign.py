"""The envelope, statistically: a 50-leg slice of each vehicle's envelope campaigns.

``params/campaigns/envelope_<vehicle>.toml`` is the envelope users fly (a real take-off from the
ground to 10-120 m, chained gotos of 5-500 m at any bearing with climbs and descents of up to
30 m, steady wind up to 8 m/s (quadplane) or 6 m/s (tail-sitter) from any direction with moderate
Dryden turbulence, the battery from full towards the low threshold);
``envelope_steady_<vehicle>.toml`` the same without the turbulence.  The first 25 runs of each
(25 take-offs, 50 legs, seeded) fly here on a 2-worker local cluster.  No run may crash or raise,
and every goto leg must arrive; the other envelope criteria are reported.  The whole campaigns
(500 runs, 1000 legs per vehicle) and their figures are in docs/guidance.md.
"""
import pyarrow.parquet as pq
import pytest

from autopilot.campaign.execute import run_campaign
from autopilot.campaign.report import write_report
from autopilot.campaign.spec import find_spec, load_spec

RUNS = 25


@pytest.mark.slow
@pytest.mark.parametrize("wind", ["steady", "turbulent"])
@pytest.mark.parametrize("vehicle", ["hybrid_quadrotor", "hybrid_plane"])
def test_fifty_envelope_legs_without_a_crash(vehicle, wind, tmp_path):
    path = find_spec(f"envelope_steady_{vehicle}" if wind == "steady" else f"envelope_{vehicle}")
    spec = load_spec(path, runs=RUNS)
    res = run_campaign(spec, tmp_path, workers=2, spec_text=path.read_text(), progress=False, say=lambda *a: None)
    assert res["flown"] == RUNS
    write_report(spec, tmp_path, figures=False)
    runs = pq.read_table(tmp_path / "runs.parquet").to_pylist()
    legs = [x for x in pq.read_table(tmp_path / "legs.parquet").to_pylist() if x["kind"] == "goto"]
    print(f"\n{vehicle}: {(tmp_path / 'summary.md').read_text()}")
    bad = [(x["run"], x["outcome"], x["crash"] or x["error"]) for x in runs if x["outcome"] in ("crashed", "error")]
    assert not bad, f"{vehicle}: runs that crashed or raised (replay: python -m autopilot.campaign replay DIR RUN): {bad}"
    late = [(x["run"], x["leg"], x["outcome"], x["distance_m"]) for x in legs if x["outcome"] != "arrived"]
    assert len(legs) == 2 * RUNS and not late, f"{vehicle}: goto legs that did not arrive: {late}"
