"""Rerun live telemetry, never on the control loop's critical path.

The loop calls :meth:`Telemetry.on_cycle` after each write: it copies plain numbers into a preallocated
ring in shared memory (no allocation beyond trivial, no lock, no I/O, never raises) and queues rare
events. A separate telemetry process (spawned, niced) opens the sink, drains the ring in batches and logs
with ``send_columns`` on two timelines, ``sim_time`` (duration, seconds: the backend's clock) and
``tick`` (the loop's cycle number); a link thread in the loop's process forwards the events to it and
reports what it says (the sink's URL, warnings). When the ring is full, telemetry rows are dropped and
counted, never control cycles; a telemetry process that dies is a warning and the loop goes on. Sinks
(``--rerun``): off (default), save, serve, web, connect, spawn; a failing sink is a warning and the run
goes on (:mod:`controller.telemetry.sinks`). See :mod:`controller.telemetry.live` for what runs where.

Channels only a simulator knows (foot forces, GIA margin, detachments, the true base pose) come from an
optional :data:`~controller.telemetry.layout.TruthProvider` the composition root passes in: a callable
returning a :class:`~controller.telemetry.layout.TruthReading` of plain arrays, so the controller core
never imports ``sim``. Without it the base pose is the plan's prediction and the feet come from FK.

Entity paths (what to look for in the viewer)

| entity | what | rows |
| --- | --- | --- |
| `world/terrain` | terrain mesh from the HeightMap, decimated to <= 20k triangles | static |
| `world/hubrobo/...` | the shipped URDF's geometry (`visual_geometries/<link>`), `world/hubrobo/tf_static` | static |
| `world/hubrobo/joint_transforms` | per-joint Transform3D (parent link -> child link), measured angles | 12 per 3D frame |
| `world/hubrobo/base_pose` | `tf#/world` -> `base_link`: true pose (truth) or the plan's prediction | 1 per 3D frame |
| `world/hubrobo/base_frame` | base frame axes (in `base_link`) | static |
| `world/plan/swing_path` | the current step's planned swing path (world) | 1 per plan |
| `world/plan/regression_plane` | a square of the step's regression plane | 1 per plan |
| `world/plan/foothold` | the step's target foothold (a goal-directed step's: coloured by its graspability) | 1 per plan |
| `world/plan/candidates` | a goal-directed step's best candidate footholds, on the terrain | 1 per plan |
| `world/plan/target` | where that step's foot aimed (its nominal stance about the pose ahead) | 1 per plan |
| `world/goal/<k>` (`/ring`, `/yaw`) | each goal on the terrain, the last one gold, an arrow for its yaw | static |
| `world/graspability` | the graspable cells on the map's surface, coloured by score (at most 50k) | static |
| `world/grippers` | one point per foot, coloured by gripper state (green holding, yellow open, orange closing, purple empty, red fault) | 1 per 3D frame |
| `world/contacts/force_n` | force arrows per foot, 0.1 m per N (truth) | 1 per 3D frame with truth |
| `world/detachments` | red marker where the world lost a grasp (truth; a planned release is not one) | 1 per detachment |
| `world/grip_lost` | magenta marker on a foot the controller believes lost, while it does | 1 per 3D frame and lost foot |
| `joints/<joint>` | [setpoint, measured] joint position, rad (`lf_yaw` ... `rf_knee`) | 1 per cycle |
| `imu/lin_acc_m_s2` | [filtered |a|, warn, slow, stop] of the reaction monitor | 1 per cycle |
| `imu/ang_acc_rad_s2` | [filtered |angular acc|, warn, slow, stop] | 1 per cycle |
| `monitor/level` | monitor level 0 normal, 1 warn, 2 slow, 3 stop | 1 per cycle |
| `gait/phase` | gait phase code (names in the series label) | 1 per cycle |
| `gait/state` | the gait phase as a state timeline (StateChange at every transition) | 1 per transition |
| `hold/limit_n` | the grippers' holding limit, N | 1 per cycle |
| `hold/world_n/<limb>` | each foot's largest |hold force| over the period (truth) | 1 per cycle with truth |
| `grip/pull_n/<limb>` | the controller's estimated pull on each foot, N | 1 per cycle |
| `grip/status/<limb>`, `grip/state/<limb>` | what the controller believes of each foot (free, holding, suspect, lost): code, and a state timeline | 1 per cycle; 1 per change |
| `contact/max_force_n` | [max gripper hold force, holding limit] (truth) | 1 per cycle with truth |
| `stability/gia_margin_m_s2` | [GIA margin, 0] (truth; below 0 the robot tips) | 1 per cycle with truth |
| `momentum/rate_n` | |dP/dt| = M |a_com| (truth) | 1 per cycle with truth |
| `momentum/planned_peak` | the plan's predicted max |dL/dt| [lin N, ang N m] | 1 per plan |
| `plan/alpha` | momentum distribution factor alpha(t) along the swing | 1 per swing cycle |
| `loop/timing_s` | [lateness, compute] of each cycle, s, logged at that cycle's tick | cycles - 1 (a cycle's timing is recorded after its hook; the last one is not logged) |
| `telemetry/dropped_rows` | telemetry rows dropped so far (ring full) | 1 per batch |
| `log/gait` | gait state transitions with their cause; INFO "<limb> released its grasp" at each planned release (truth) | 1 per transition / release |
| `log/monitor` | monitor decisions (level changes) | 1 per decision |
| `log/grip` | hold-force guard levels, GRIP LOST (ERROR, with phase and estimated pull), recoveries | 1 per event |
| `log/faults` | ERROR: device faults, planning failures, and DETACHMENT (the world lost a grasp, with its force and phase) | 1 per event |

The layout (:mod:`controller.telemetry.blueprint`) is sent with every recording.
| `log/plan` | each new step plan in one line | 1 per plan |
"""

from controller.telemetry.layout import TruthProvider, TruthReading
from controller.telemetry.live import Telemetry, TelemetryStats, TelemetryWarning
from controller.telemetry.logger import Thresholds
from controller.telemetry.sinks import MODES, SinkSpec, TelemetryError

__all__ = ["MODES", "SinkSpec", "Telemetry", "TelemetryError", "TelemetryStats", "TelemetryWarning",
           "Thresholds", "TruthProvider", "TruthReading"]
