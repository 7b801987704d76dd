"""What an operator sees of the grips in a Rerun recording: each foot's estimated pull against the
holding limit, what the controller believes of each foot, a marker on a foot it believes lost, and the
grip log (guard, losses, recoveries)."""

from __future__ import annotations

import argparse
from collections import defaultdict

import pytest
from rerun.chunk import RrdReader

from tests.controller.telemetry.rrd import values

from controller.cli.fault_args import add_fault_args
from controller.cli.sim_cmd import add_sim_args, simulate
from controller.config import load_config

pytestmark = pytest.mark.slow  # a walk with its telemetry process

# grip/status/<limb> codes, in the order of the telemetry's table (controller/telemetry/__init__.py: "free,
# holding, suspect, lost"): 0, 1, 2, 3
HOLDING_CODE, LOST_CODE = 1.0, 3.0
ROW_S = 1.0 / 100.0  # --rerun-hz's default, 100: a row of time series every 10 ms of sim time


@pytest.fixture(scope="module")
def recording(tmp_path_factory):
    path = tmp_path_factory.mktemp("grip") / "walk.rrd"
    p = argparse.ArgumentParser()
    add_sim_args(p)
    add_fault_args(p, world_only=True)
    # the rock under rf crumbles while lh swings; a second and a half of the walk is enough
    args = p.parse_args(["--quiet", "--fault", "detach:rf@0.6", "--rerun", "save", "--rerun-path", str(path)])
    summary = simulate(load_config(), args, max_s=1.5)
    chunks = defaultdict(list)
    for c in RrdReader(path).stream().to_chunks():
        if not c.is_static:
            chunks[c.entity_path].append(c)
    return summary, chunks


def test_every_foot_has_its_estimated_pull_and_its_true_hold_against_the_holding_limit(recording):
    summary, chunks = recording
    limit = values(chunks["/hold/limit_n"], "Scalars:scalars")
    assert len(limit) > 100 and {s[0] for s in limit} == {0.9}  # the robot's holding force, [sim] holding_force_n
    for limb in ("lf", "lh", "rh", "rf"):
        assert len(values(chunks[f"/grip/pull_n/{limb}"], "Scalars:scalars")) > 100
        world = [s[0] for s in values(chunks[f"/hold/world_n/{limb}"], "Scalars:scalars")]
        assert len(world) > 100 and max(world) < 0.9
    # the world's hold on rf is gone from the injected loss on
    rf = values(chunks["/hold/world_n/rf"], "Scalars:scalars")
    assert rf[-1] == [0.0]


def test_the_log_has_exactly_the_injected_loss_as_errors_with_force_and_phase(recording):
    """One ERROR for the world's detachment of rf (log/faults), one for the controller seeing it
    (log/grip); the planned release of lh before it is an INFO line of the gait log."""
    summary, chunks = recording
    faults = list(zip(values(chunks["/log/faults"], "TextLog:text"), values(chunks["/log/faults"], "TextLog:level")))
    assert [(t[0].split(":")[0], lv[0]) for t, lv in faults] == [("DETACHMENT", "ERROR")]
    text = faults[0][0][0]
    assert text.startswith("DETACHMENT: rf lost its grasp in swing, step 0: injected fault (the hold carried ")
    grip_errors = [t[0] for t, lv in zip(values(chunks["/log/grip"], "TextLog:text"),
                                         values(chunks["/log/grip"], "TextLog:level")) if lv[0] == "ERROR"]
    assert len(grip_errors) == 1 and grip_errors[0].startswith("GRIP LOST: rf in swing")
    assert "estimated pull" in grip_errors[0]
    gait = list(zip(values(chunks["/log/gait"], "TextLog:text"), values(chunks["/log/gait"], "TextLog:level")))
    assert ([t[0] for t, _ in gait if "released its grasp" in t[0]], {lv[0] for t, lv in gait if "released" in t[0]}) \
        == (["lh released its grasp (release, step 0)"], {"INFO"})


def timed(chunks, name: str) -> list[tuple[float, object]]:
    """(sim time in s, value) of every row of ``name``, in time order."""
    out = []
    for c in chunks:
        b = c.to_record_batch()
        if name in b.schema.names:
            out.extend(zip((t.total_seconds() for t in b.column("sim_time").to_pylist()), b.column(name).to_pylist()))
    return sorted(out, key=lambda tv: tv[0])


def test_the_foot_the_controller_lost_is_marked_and_logged(recording):
    """rf's status reads holding (1) until the controller finds the loss and lost (3) from the first row
    after it; its state timeline says 'holding' from the start and 'lost' within one row of the loss."""
    summary, chunks = recording
    loss = summary["grip_losses"][0]
    assert loss["limb"] == "rf"
    t_loss = loss["t_s"]
    status = [(t, v[0]) for t, v in timed(chunks["/grip/status/rf"], "Scalars:scalars")]
    before = [code for t, code in status if t < t_loss - 1e-9]
    after = [code for t, code in status if t >= t_loss - 1e-9]
    assert len(before) > 10 and set(before) == {HOLDING_CODE}  # rf supports while lh swings
    assert after and after[0] == LOST_CODE
    states = [(t, v[0]) for t, v in timed(chunks["/grip/state/rf"], "StateChange:state")]
    assert [name for _, name in states[:2]] == ["holding", "lost"] and states[0][0] == 0.0
    assert t_loss - 1e-9 <= states[1][0] < t_loss + ROW_S
    marks = timed(chunks["/world/grip_lost"], "Points3D:positions")
    assert marks and min(t for t, _ in marks) >= t_loss - 1e-9  # marked only once it is believed lost
    texts = [t[0] for t in values(chunks["/log/grip"], "TextLog:text")]
    assert any(t.startswith("GRIP LOST: rf") for t in texts)
