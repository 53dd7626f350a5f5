#!/usr/bin/env python3
"""Python mirror of npidd's IPC contract (Rust crate `ipc`, daemon/ipc) for iceoryx2 0.10.0.

ctypes Structures with exactly the Rust layouts and type names (State, Event, Setpoint, Timing),
the enum name tables, the service names under a prefix, and a small CLI:

    python3 clients/python/npid_ipc.py state  --prefix NAME [--joint J] --count N
    python3 clients/python/npid_ipc.py events --prefix NAME --count N
    python3 clients/python/npid_ipc.py timing --prefix NAME --count N
    python3 clients/python/npid_ipc.py joints --prefix NAME

`state` waits up to 10 s (--timeout) for the service (exit 1 if absent), then prints N consecutive
samples as JSON lines: every field under its Rust name, NaN as null, flags as integers, enums as
their names. J defaults to the only (or, sorted by name, the first) joint found under the prefix.

It needs the `iceoryx2` package (PyPI iceoryx2==0.10.0). When that is not importable by the
running interpreter, the script re-executes itself with the repository's venv
(<repo>/.venv/bin/python, created by ops/python-env.sh) if there is one.

Keep this file in step with daemon/ipc/src/types.rs: the layout test in
tests/interop/test_npid_ipc.py and iceoryx2's own type check (name, size, alignment) catch drift.
"""

import ctypes
import json
import math
import os
import pathlib
import sys
import time

_HERE = pathlib.Path(__file__).resolve()
_REPO = _HERE.parents[2]

try:
    import iceoryx2 as iox2
except ImportError:  # pragma: no cover - exercised when run with the system python
    iox2 = None
    _venv_python = _REPO / ".venv" / "bin" / "python"
    if (
        __name__ == "__main__"
        and _venv_python.exists()
        and os.environ.get("NPID_IPC_REEXEC") != "1"
    ):
        os.environ["NPID_IPC_REEXEC"] = "1"
        os.execv(str(_venv_python), [str(_venv_python), str(_HERE), *sys.argv[1:]])

DETAIL_LEN = 240
ALL_JOINTS = 0xFF

# ---------------------------------------------------------------------------------------------
# Enums (names and values as in types.rs)
# ---------------------------------------------------------------------------------------------

RUN_STATE = ["Idle", "Armed", "Running", "Stopped", "Tripped"]
TRIP_REASON = [
    "None", "PositionGuard", "VelocityGuard", "CurrentGuard", "ZetaGuard", "Overrun",
    "BusErrors", "DeviceAlert", "Supervisor", "NotFinite", "SetpointGuard", "TemperatureGuard",
    "VoltageGuard", "Watchdog", "Shutdown",
]
CONTROL_KIND = ["Status", "StartRun", "Stop", "Arm", "Disarm", "SetParams", "ClearTrip"]
REFUSAL_REASON = [
    "None", "NotArmed", "Tripped", "Running", "NotRunning", "OutOfEnvelope", "NotFinite",
    "UnknownKey", "BusDown", "BadRequest", "UnknownJoint", "HardwareError", "Busy", "Internal",
]
REFERENCE_SHAPE = ["Config", "Sine", "Step", "Hold", "External"]
EVENT_KIND = [
    "RunStarted", "RunEnded", "GuardTrip", "OverrunBurst", "BusFault", "BusRecovered",
    "ClientCommand", "DaemonStarted", "DaemonStopping", "TripCleared", "ParamsChanged",
    "SetpointRefused", "ForeignWrite", "UnexpectedMotion", "SafeStateUnverified",
    "SafeStateVerified", "ForeignOpener", "BusLost",
]
LINK_STATE = ["Up", "Down"]
SAFE_CHECK = ["NotApplicable", "Verified", "Unverified"]
# ParamKey: id -> config name (id 0 is never valid)
PARAM_KEYS = {
    1: "gamma_link", 2: "k_delta", 3: "zeta0", 4: "zeta_leak", 5: "zeta_soft", 6: "tail_kd",
    7: "tail_err_thresh_deg", 8: "tail_err_full_deg", 9: "fric_coulomb", 10: "fric_vel_scale",
    11: "alpha", 12: "gamma_adapt", 13: "sigma_mod", 14: "rbf_width", 15: "max_control",
    16: "torque_to_current", 17: "control_output_scale", 18: "command_sign",
    19: "current_bias_raw", 20: "max_current_raw", 21: "max_current_slew",
    22: "predict_horizon_sec", 23: "qd_lpf_alpha", 24: "max_abs_e_dot", 25: "integral_limit",
    26: "q_abs_guard_deg", 27: "kp", 28: "ki", 29: "kd", 30: "kf", 31: "vf",
}
PARAM_IDS = {v: k for k, v in PARAM_KEYS.items()}

# Heartbeat event ids (services.rs heartbeat_id)
HEARTBEAT_BEAT, HEARTBEAT_CREATED, HEARTBEAT_DROPPED, HEARTBEAT_DEAD, HEARTBEAT_DEGRADED = 1, 2, 3, 4, 5


def enum_name(table, value):
    """The name of `value` in `table`, or the integer itself when unknown."""
    return table[value] if 0 <= value < len(table) else value


# ---------------------------------------------------------------------------------------------
# Message types
# ---------------------------------------------------------------------------------------------

_F64 = ctypes.c_double
_U64 = ctypes.c_uint64

STATE_F64_FIELDS = [
    "t_run_s", "q_ref_rad", "qd_ref_rad_s", "q_rad", "qd_raw_rad_s", "qd_f_rad_s", "e_rad",
    "e_dot_rad_s", "e_int", "psi", "psi_dot", "kappa_delta", "nussbaum_n", "zeta", "zeta_dot",
    "psi_hat_norm", "u_raw", "u_cmd", "u_aux", "u_fric", "tail_activation",
    "current_from_u_raw", "goal_current_raw",
]


class State(ctypes.Structure):
    """npid::State.v2: one sample per cycle per joint."""

    _fields_ = (
        [("seq", _U64), ("run_id", _U64), ("t_mono_ns", _U64)]
        + [(name, _F64) for name in STATE_F64_FIELDS]
        + [
            ("wake_lateness_ns", ctypes.c_int64),
            ("cycle_time_ns", _U64),
            ("bus_time_ns", _U64),
            ("present_velocity_raw", ctypes.c_int32),
            ("present_position_raw", ctypes.c_int32),
            ("skipped_periods", ctypes.c_uint32),
            ("bus_errors", ctypes.c_uint32),
            ("goal_current_register", ctypes.c_int16),
            ("present_current_raw", ctypes.c_int16),
            ("saturated", ctypes.c_uint8),
            ("run_state", ctypes.c_uint8),
            ("trip_reason", ctypes.c_uint8),
            ("alert", ctypes.c_uint8),
            ("device_goal_current", ctypes.c_int16),
            ("device_torque_enable", ctypes.c_uint8),
            ("device_bus_watchdog", ctypes.c_uint8),
            ("link", ctypes.c_uint8),
            ("safe", ctypes.c_uint8),
            ("_reserved", ctypes.c_uint8 * 2),
        ]
    )
    ENUMS = {"run_state": RUN_STATE, "trip_reason": TRIP_REASON, "link": LINK_STATE,
             "safe": SAFE_CHECK}

    @staticmethod
    def type_name():
        return "npid::State.v2"


class Setpoint(ctypes.Structure):
    """npid::Setpoint.v1: external reference for a joint."""

    _fields_ = [("seq", _U64), ("q_ref_rad", _F64), ("qd_ref_rad_s", _F64)]
    ENUMS = {}

    @staticmethod
    def type_name():
        return "npid::Setpoint.v1"


class Event(ctypes.Structure):
    """npid::Event.v2. `reason` is a TripReason for GuardTrip/RunEnded/TripCleared, a
    RefusalReason for SetpointRefused, a ControlKind for ClientCommand, 0 otherwise."""

    _fields_ = [
        ("seq", _U64),
        ("t_mono_ns", _U64),
        ("run_id", _U64),
        ("value", _F64),
        ("kind", ctypes.c_uint8),
        ("joint", ctypes.c_uint8),
        ("reason", ctypes.c_uint8),
        ("_reserved", ctypes.c_uint8 * 5),
        ("detail", ctypes.c_uint8 * DETAIL_LEN),
    ]
    ENUMS = {"kind": EVENT_KIND}

    @staticmethod
    def type_name():
        return "npid::Event.v2"


class Timing(ctypes.Structure):
    """npid::Timing.v1: loop timing statistics over the last window (ns)."""

    _fields_ = [
        ("seq", _U64), ("t_mono_ns", _U64), ("window_s", _F64),
        ("lateness_p50_ns", ctypes.c_int64), ("lateness_p99_ns", ctypes.c_int64),
        ("lateness_p999_ns", ctypes.c_int64), ("lateness_max_ns", ctypes.c_int64),
        ("cycle_p50_ns", _U64), ("cycle_p99_ns", _U64), ("cycle_max_ns", _U64),
        ("bus_p50_ns", _U64), ("bus_p99_ns", _U64), ("bus_max_ns", _U64),
        ("overruns", _U64), ("cycles", _U64),
    ]
    ENUMS = {}

    @staticmethod
    def type_name():
        return "npid::Timing.v1"


# Sizes fixed by the Rust compile-time assertions.
assert ctypes.sizeof(State) == 264 and ctypes.alignment(State) == 8
assert ctypes.sizeof(Setpoint) == 24
assert ctypes.sizeof(Event) == 40 + DETAIL_LEN and ctypes.alignment(Event) == 8
assert ctypes.sizeof(Timing) == 120


def _text(arr):
    raw = bytes(arr).split(b"\0", 1)[0]
    return raw.decode("utf-8", errors="ignore")


def to_dict(msg):
    """Every field of a message under its Rust name: NaN -> None, integer flags as integers,
    enums as names, fixed text as str. Reserved fields (leading '_') are left out."""
    out = {}
    for name, ctype in msg._fields_:
        if name.startswith("_"):
            continue
        v = getattr(msg, name)
        if name in msg.ENUMS:
            v = enum_name(msg.ENUMS[name], v)
        elif ctype is _F64:
            v = None if math.isnan(v) else v
        elif isinstance(v, ctypes.Array):
            v = _text(v)
        out[name] = v
    if isinstance(msg, Event):
        kind = out["kind"]
        if kind in ("GuardTrip", "RunEnded", "TripCleared"):
            out["reason"] = enum_name(TRIP_REASON, msg.reason)
        elif kind == "SetpointRefused":
            out["reason"] = enum_name(REFUSAL_REASON, msg.reason)
        elif kind == "ClientCommand":
            out["reason"] = enum_name(CONTROL_KIND, msg.reason)
    return out


def to_json(msg):
    """One JSON line; +-inf (not valid JSON) become strings "inf"/"-inf"."""
    d = to_dict(msg)
    for k, v in d.items():
        if isinstance(v, float) and not math.isfinite(v):
            d[k] = "inf" if v > 0 else "-inf"
    return json.dumps(d, allow_nan=False)


# ---------------------------------------------------------------------------------------------
# Services
# ---------------------------------------------------------------------------------------------


def state_service_name(prefix, joint):
    return f"{prefix}/joint/{joint}/state"


def setpoint_service_name(prefix, joint):
    return f"{prefix}/joint/{joint}/setpoint"


def events_service_name(prefix):
    return f"{prefix}/events"


def timing_service_name(prefix):
    return f"{prefix}/timing"


def control_service_name(prefix):
    return f"{prefix}/control"


def heartbeat_service_name(prefix):
    return f"{prefix}/heartbeat"


def _require_iox2():
    if iox2 is None:
        sys.stderr.write(
            "npid_ipc: the Python package iceoryx2 (==0.10.0) is not importable; "
            "run ops/python-env.sh and use .venv/bin/python\n"
        )
        sys.exit(1)


def list_joints(prefix):
    """Joint names with a state service under `prefix`, sorted."""
    _require_iox2()
    head = f"{prefix}/joint/"
    joints = set()
    for details in iox2.Service.list(iox2.config.global_config(), iox2.ServiceType.Ipc):
        name = details.name().to_string()
        if name.startswith(head) and name.endswith("/state"):
            joint = name[len(head) : -len("/state")]
            if joint and "/" not in joint:
                joints.add(joint)
    return sorted(joints)


def make_node(name="npid-py"):
    _require_iox2()
    return iox2.NodeBuilder.new().name(iox2.NodeName.new(name)).create(iox2.ServiceType.Ipc)


def open_pubsub(node, service_name, payload_type):
    """Opens (never creates) a publish-subscribe service of the contract."""
    return (
        node.service_builder(iox2.ServiceName.new(service_name))
        .publish_subscribe(payload_type)
        .open()
    )


def _wait_open(node, service_name, payload_type, deadline):
    last = None
    while True:
        try:
            return open_pubsub(node, service_name, payload_type)
        except Exception as e:  # PublishSubscribeOpenError (DoesNotExist, ...)
            last = e
        if time.monotonic() >= deadline:
            raise TimeoutError(f"service {service_name!r} not available: {last!r}")
        time.sleep(0.05)


def _wait_joint(prefix, deadline):
    while True:
        joints = list_joints(prefix)
        if joints:
            return joints[0]
        if time.monotonic() >= deadline:
            raise TimeoutError(f"no joint state service under prefix {prefix!r}")
        time.sleep(0.05)


def receive(subscriber, payload_type, count, timeout):
    """Yields up to `count` payload copies; stops when no sample arrived within `timeout` s."""
    got = 0
    last = time.monotonic()
    while got < count:
        sample = subscriber.receive()
        if sample is None:
            if time.monotonic() - last > timeout:
                raise TimeoutError(f"no sample for {timeout} s after {got} of {count}")
            time.sleep(0.001)
            continue
        value = payload_type.from_buffer_copy(sample.payload().contents)
        sample.delete()
        got += 1
        last = time.monotonic()
        yield value


# ---------------------------------------------------------------------------------------------
# CLI
# ---------------------------------------------------------------------------------------------


def _parse(argv):
    import argparse

    p = argparse.ArgumentParser(prog="npid_ipc.py", description=__doc__.split("\n\n")[0])
    sub = p.add_subparsers(dest="cmd", required=True)
    for name in ("state", "events", "timing"):
        s = sub.add_parser(name)
        s.add_argument("--prefix", required=True)
        s.add_argument("--count", type=int, required=True)
        s.add_argument("--timeout", type=float, default=10.0,
                       help="seconds to wait for the service, and between samples (default 10)")
        if name == "state":
            s.add_argument("--joint", default=None)
    j = sub.add_parser("joints")
    j.add_argument("--prefix", required=True)
    return p.parse_args(argv)


def main(argv=None):
    args = _parse(sys.argv[1:] if argv is None else argv)
    _require_iox2()
    iox2.set_log_level_from_env_or(iox2.LogLevel.Error)
    if args.cmd == "joints":
        for joint in list_joints(args.prefix):
            print(joint)
        return 0
    deadline = time.monotonic() + args.timeout
    node = make_node()
    try:
        if args.cmd == "state":
            joint = args.joint or _wait_joint(args.prefix, deadline)
            service = _wait_open(node, state_service_name(args.prefix, joint), State, deadline)
            payload_type = State
        elif args.cmd == "events":
            service = _wait_open(node, events_service_name(args.prefix), Event, deadline)
            payload_type = Event
        else:
            service = _wait_open(node, timing_service_name(args.prefix), Timing, deadline)
            payload_type = Timing
    except TimeoutError as e:
        sys.stderr.write(f"npid_ipc: {e}\n")
        return 1
    subscriber = service.subscriber_builder().create()
    try:
        for msg in receive(subscriber, payload_type, args.count, args.timeout):
            sys.stdout.write(to_json(msg) + "\n")
            sys.stdout.flush()
    except TimeoutError as e:
        sys.stderr.write(f"npid_ipc: {e}\n")
        return 1
    except KeyboardInterrupt:
        return 130
    finally:
        subscriber.delete()
    return 0


if __name__ == "__main__":
    sys.exit(main())
