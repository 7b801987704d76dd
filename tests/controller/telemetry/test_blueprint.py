"""The layout an operator gets with every recording, and a log that tells the truth, read back from
the .rrd a newcomer's command writes: ``astroclimb sim --cycles 1 --rerun save run.rrd --json``.

- The recording holds the blueprint (Rerun's own blueprint store): the 3D world, the gait and hold
  timelines, the log, each foot's hold force against the limit, the GIA margin, the IMU against the
  monitor's thresholds, the joints per limb and the loop's timing, on the ``sim_time`` timeline.
- A clean walk has no ERROR anywhere and nothing in ``log/faults``: the four planned releases are
  INFO lines of the gait log (they used to be four "DETACHMENT" errors).
- A robot's recording (no ground truth) has the same layout without the truth-only GIA panel.
"""

from __future__ import annotations

import json
import subprocess
import sys
from collections import defaultdict

import pytest
from rerun.chunk import RrdReader

from controller.telemetry import SinkSpec, Telemetry

from .test_live import run_walk

pytestmark = pytest.mark.slow  # a real walk recorded to a file, read back

LIMBS = ("lf", "lh", "rh", "rf")


def _blueprint(path) -> tuple[list[str], list[str]]:
    """(view names, time panel timelines) of the recording's blueprint store."""
    reader = RrdReader(path)
    stores = reader.blueprints()
    assert len(stores) == 1, "the recording holds no blueprint"
    names, timelines = [], []
    for c in reader.stream(store=stores[0]).to_chunks():
        b = c.to_record_batch()
        for col in b.schema.names:
            if col == "ViewBlueprint:display_name":
                names += [v[0] for v in b.column(col).to_pylist() if v]
            if col == "TimePanelBlueprint:timeline":
                timelines += [v[0] for v in b.column(col).to_pylist() if v]
    return names, timelines


def _logs(path) -> dict[str, list[tuple[str, str]]]:
    """Every text log entity's (level, text) lines."""
    out: dict[str, list[tuple[str, str]]] = defaultdict(list)
    for c in RrdReader(path).stream().to_chunks():
        b = c.to_record_batch()
        if "TextLog:text" in b.schema.names:
            for t, lv in zip(b.column("TextLog:text").to_pylist(), b.column("TextLog:level").to_pylist()):
                out[str(c.entity_path)].append((lv[0] if lv else "", t[0]))
    return out


def _states(path, entity: str) -> list[str]:
    """The states of a StateChange entity in the order of sim time."""
    out = []
    for c in RrdReader(path).stream().to_chunks():
        if str(c.entity_path) == entity and not c.is_static:
            b = c.to_record_batch()
            out += list(zip(b.column("sim_time").to_pylist(), b.column("tick").to_pylist(),
                            [v[0] for v in b.column("StateChange:state").to_pylist()]))
    return [state for *_, state in sorted(out)]


@pytest.fixture(scope="module")
def clean_walk(tmp_path_factory):
    where = tmp_path_factory.mktemp("clean")
    out = subprocess.run([sys.executable, "-m", "controller.cli", "sim", "--cycles", "1", "--rerun", "save", "run.rrd",
                          "--json"], cwd=where, capture_output=True, text=True, timeout=600)
    assert out.returncode == 0, out.stderr[-3000:]
    return json.loads(out.stdout.strip().splitlines()[-1]), where / "run.rrd"


# what an operator finds on screen, as the issue lists it (the views' titles)
ROBOT_VIEWS = ["World", "Gait phase and holds", "Log", "Hold force per foot (N) vs holding limit",
               "IMU |a| (m/s^2) vs monitor limits", "IMU |alpha| (rad/s^2) vs monitor limits",
               *(f"{limb} joints (rad): setpoint vs measured" for limb in LIMBS), "Loop timing (s)"]
TRUTH_VIEWS = ["GIA margin (m/s^2) vs 0"]


def test_the_recording_holds_the_robots_layout_on_the_sim_time_timeline(clean_walk):
    summary, path = clean_walk
    names, timelines = _blueprint(path)
    assert sorted(names) == sorted(ROBOT_VIEWS + TRUTH_VIEWS)
    assert timelines == ["sim_time"]


def test_a_clean_walk_logs_its_planned_releases_as_info_and_no_error(clean_walk):
    summary, path = clean_walk
    assert summary["steps_completed"] == 4 and summary["detachments"] == []
    logs = _logs(path)
    assert logs.get("/log/faults", []) == []
    assert [line for lines in logs.values() for line in lines if line[0] == "ERROR"] == []
    releases = [line for line in logs["/log/gait"] if "released its grasp" in line[1]]
    released = [t["limb"] for t in summary["transitions"] if t["to"] == "release"]  # the gait's order
    assert len(released) == 4
    assert [(lv, text.split()[0]) for lv, text in releases] == [("INFO", limb) for limb in released]


def test_the_gait_phase_is_a_timeline_of_states(clean_walk):
    summary, path = clean_walk
    states = _states(path, "/gait/state")
    assert states == [t["to"] for t in summary["transitions"]]  # every phase change, none missed
    assert states[-1] == "done" and states.count("swing") == 4 and states.count("base_move") == 4
    assert set(_states(path, "/grip/state/lh")) >= {"holding", "free"}


def test_a_robots_recording_has_the_same_layout_without_the_truth_panels(model, tmp_path):
    path = tmp_path / "robot.rrd"

    def factory(ctrl, backend, loop):  # no truth provider: what `run` on the robot records
        return Telemetry(SinkSpec("save", path=path), controller=ctrl, loop=loop, announce=None).start()

    _, _, _, tel = run_walk(model, factory, steps=1, seconds=1.0)
    tel.close()
    names, timelines = _blueprint(path)
    assert sorted(names) == sorted(ROBOT_VIEWS)
    assert timelines == ["sim_time"]
