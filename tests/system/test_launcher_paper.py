"""The paper's case (22 agent processes, ideal vehicles, 50 Hz) through ``cgvf up``.

1. Without a link model it meets all three objectives (max |phi| < 1e-2 and centroid error
   < 1e-2 over the final window, every final neighbour distance in (r, R), no pair <= r at
   any recorded instant) and agrees with ``cgvf sim`` on the same scenario:
   - final max |phi| and centroid error both below 1e-2 (the sim's are ~1e-6; the swarm's
     sampled-data loop is not expected to match them digit for digit),
   - the final neighbour distances of both within 0.05 rad of each other at both ends of the
     range (the formation spacing is set by the barrier, not by the integrator),
   - the recorded minimum pair distance over the run within 0.05 rad of the simulator's.
   No agent process imports numpy (their exit lines say so).
2. With 100 ms delay and 20 % loss on every link every pair stays > r (what the design
   guarantees); the other objectives are printed, not asserted.

Neither runs the scenario's 60 s: what each asserts is settled well before. Recorded 60 s runs of
this case meet every objective from t = 30 s (max |phi| ~2e-3, a fifth of 1e-2; the slowest
seen, 40 s) and both ends of the neighbour range are fixed by then, so case 1 runs 45 s. Under
delay and loss the closest approach after t = 0 comes in the first 20 s (the minimum per 10 s:
0.426 at t = 0, 0.453, 0.467, then flat at 0.468), so case 2 runs 30 s.
"""

from __future__ import annotations

import json
import subprocess
import sys
from pathlib import Path

import pytest

from swarm.procs import pids_with_tag

BIN = Path(sys.executable).parent
PAPER = Path(__file__).resolve().parents[2] / "scenarios" / "paper-torus.toml"
R_SAFE = 0.4
R_SENSE = 0.6
CONVERGED_BY_S = "45"  # --duration-s of the objectives run: the slowest convergence seen plus a 5 s window
SETTLED_BY_S = "30"  # --duration-s of the safety-only run: past its closest approach


def _run(argv: list[str], timeout_s: float) -> subprocess.CompletedProcess[str]:
    return subprocess.run(argv, capture_output=True, text=True, timeout=timeout_s, start_new_session=True)


@pytest.mark.slow
def test_paper_case_meets_the_objectives_and_agrees_with_sim(
    tmp_path: Path, paper_sim_case1: tuple[Path, subprocess.CompletedProcess[str]]
) -> None:
    swarm_dir = tmp_path / "swarm"
    up = _run(
        [str(BIN / "cgvf"), "up", str(PAPER), "--out", str(swarm_dir), "--no-progress",
         "--duration-s", CONVERGED_BY_S],
        400.0,
    )  # fmt: skip
    assert up.returncode == 0, up.stdout + up.stderr
    # cgvf sim of the same file (its first case, case1, is what cgvf up ran), once per session
    sim_dir, sim = paper_sim_case1
    assert sim.returncode == 0, sim.stdout + sim.stderr
    swarm = json.loads((swarm_dir / "metrics.json").read_text())
    ref = json.loads((sim_dir / "metrics.json").read_text())
    shown = ("surface_convergence", "ordering_flexible", "recorder")
    print(json.dumps({k: swarm[k] for k in shown}, indent=1))
    assert swarm["recorder"]["robots_heard"] == list(range(22))
    assert swarm["recorder"]["gaps_total"] == 0
    assert swarm["surface_convergence"]["max_abs_phi"] < 1e-2
    flex = swarm["ordering_flexible"]
    assert flex["centroid_error"] < 1e-2
    assert R_SAFE < flex["neighbour_distance_min"] and flex["neighbour_distance_max"] < R_SENSE
    assert flex["isolated_robots"] == 0 and flex["neighbour_graph_components"] == 1
    assert flex["min_pair_distance_all_time"] > R_SAFE
    ref_flex = ref["ordering_flexible"]
    assert abs(flex["neighbour_distance_min"] - ref_flex["neighbour_distance_min"]) < 0.05
    assert abs(flex["neighbour_distance_max"] - ref_flex["neighbour_distance_max"]) < 0.05
    assert abs(flex["min_pair_distance_all_time"] - ref_flex["min_pair_distance_all_time"]) < 0.05
    assert pids_with_tag(str(swarm_dir)) == []
    # the paper's case runs on floats: no agent process imported numpy (cgvf.lazy; each says
    # so in its exit line)
    exits = [(swarm_dir / "logs" / f"agent-{i}.log").read_text() for i in range(22)]
    assert [log.count("numpy not imported)") for log in exits] == [1] * 22


@pytest.mark.slow
def test_paper_case_with_100ms_delay_and_20pct_loss_keeps_every_pair_apart(tmp_path: Path) -> None:
    out = tmp_path / "lossy"
    up = _run(
        [str(BIN / "cgvf"), "up", str(PAPER), "--out", str(out), "--no-progress", "--no-figures",
         "--link-delay", "0.1", "--link-loss", "0.2", "--exit-zero", "--duration-s", SETTLED_BY_S],
        400.0,
    )  # fmt: skip
    assert up.returncode == 0, up.stdout + up.stderr
    metrics = json.loads((out / "metrics.json").read_text())
    print(up.stdout)  # the other objectives: reported, not asserted
    links = metrics["links"]
    assert links["dropped"] > 0, "the link model dropped nothing: it was not applied"
    assert metrics["ordering_flexible"]["min_pair_distance_all_time"] > R_SAFE
    assert metrics["recorder"]["robots_unrecorded"] == []
