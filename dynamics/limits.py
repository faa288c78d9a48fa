"""Joint limits and efforts of the leg joints: read from the URDF, or given for the joints that
have none (a default and/or per-joint values, as a number or a TOML file), written into the XML so
that Pinocchio reads a limited, actuated 1-dof joint."""
from __future__ import annotations

import tomllib
import xml.etree.ElementTree as ET
from pathlib import Path

import numpy as np

from .urdf import URDFError, read_robot_file, some_names

LIMITS_HELP = ("give limits with joint_limits=R (every unlimited joint gets [-R, R] rad; "
               "--joint-limits R on the command line) or a TOML file (default = [lo, hi] and/or "
               "a [joints] table of name = [lo, hi])")
EFFORT_HELP = ("give it with effort=N (every leg joint without one gets N, in N m or N; --effort N on the "
               "command line) or a TOML file (default = N and/or a [joints] table of name = N)")


def effort_option(effort):
    """effort -> (default N or None, {joint: N}, description), like limit_option."""
    if effort is None:
        return None, {}, ""

    def positive(value, where):
        if isinstance(value, bool) or not isinstance(value, (int, float)) or not (np.isfinite(value) and value > 0):
            raise ValueError(f"{where} = {value!r}: an effort must be a finite number > 0 (N m or N)")
        return float(value)

    if isinstance(effort, (int, float)) and not isinstance(effort, bool):
        n = positive(effort, "effort")
        return n, {}, f"the default effort {n:g}"
    file = Path(effort)
    try:
        data = tomllib.loads(read_robot_file(file, "TOML file of joint efforts").decode("utf-8"))
    except FileNotFoundError:
        raise FileNotFoundError(f"effort file not found: {file}") from None
    except (OSError, UnicodeDecodeError, tomllib.TOMLDecodeError) as err:
        raise ValueError(f"{file}: not a readable TOML file of joint efforts ({err})") from None
    if set(data) - {"default", "joints"} or not isinstance(data.get("joints", {}), dict):
        raise ValueError(f"{file}: expected only 'default = N' and a [joints] table, got {sorted(data)}")
    default = positive(data["default"], f"{file}: default") if "default" in data else None
    return default, {name: positive(v, f"{file}: joints.{name}") for name, v in data.get("joints", {}).items()}, str(file)


def set_effort(path, legs, effort):
    """Give leg joints the efforts of the option (in the XML, as set_limits does limits): the
    default to joints whose URDF has none, a [joints] entry to its joint whatever the URDF says."""
    default, per_joint, where = effort_option(effort)
    leg_names = {j.get("name") for leg in legs for j in leg}
    missing = sorted(set(per_joint) - leg_names)
    if missing:
        raise URDFError(path, f"efforts given for {missing}, which are not leg joints (leg joints: {sorted(leg_names)})")
    given = []
    for j in (j for leg in legs for j in leg):
        name, limit = j.get("name"), j.find("limit")
        absent = limit is None or limit.get("effort") is None
        if name in per_joint or (absent and default is not None):
            if limit is None:
                limit = ET.SubElement(j, "limit")
            limit.set("effort", repr(per_joint.get(name, default)))
            given.append((name, where + (" (the URDF has none)" if absent else "")))
    return tuple(given)


def limit_option(joint_limits):
    """joint_limits -> (default (lo, hi) or None, {joint: (lo, hi)}, description)."""
    if joint_limits is None:
        return None, {}, ""
    if isinstance(joint_limits, (int, float)) and not isinstance(joint_limits, bool):
        r = float(joint_limits)
        if not (np.isfinite(r) and r > 0):
            raise ValueError(f"joint_limits={joint_limits!r}: a default span must be a finite angle > 0 rad")
        return (-r, r), {}, f"the default span [-{r:g}, {r:g}] rad"
    file = Path(joint_limits)
    try:
        data = tomllib.loads(read_robot_file(file, "TOML file of joint limits").decode("utf-8"))
    except FileNotFoundError:
        raise FileNotFoundError(f"joint limits file not found: {file}") from None
    except RecursionError:   # tomllib reads nested tables recursively
        raise ValueError(f"{file}: tables nested too deeply for a TOML file of joint limits") from None
    except (OSError, UnicodeDecodeError, tomllib.TOMLDecodeError) as err:
        raise ValueError(f"{file}: not a readable TOML file of joint limits ({err})") from None
    unknown = set(data) - {"default", "joints"}
    if unknown or not isinstance(data.get("joints", {}), dict):
        raise ValueError(f"{file}: expected only 'default = [lo, hi]' and a [joints] table, got {sorted(data)}")

    def pair(value, where):
        ok = (isinstance(value, list) and len(value) == 2
              and all(isinstance(v, (int, float)) and not isinstance(v, bool) for v in value)
              and all(np.isfinite(value)) and value[0] < value[1])
        if not ok:
            raise ValueError(f"{file}: {where} = {value!r} must be [lower, upper] finite radians, lower < upper")
        return float(value[0]), float(value[1])

    default = pair(data["default"], "default") if "default" in data else None
    joints = {name: pair(v, f"joints.{name}") for name, v in data.get("joints", {}).items()}
    return default, joints, str(file)


def set_limits(path, legs, joint_limits):
    """Give every leg joint finite limits (in the XML, so Pinocchio reads a limited 1-dof joint)."""
    default, per_joint, where = limit_option(joint_limits)
    leg_names = {j.get("name") for leg in legs for j in leg}
    missing = sorted(set(per_joint) - leg_names)
    if missing:
        raise URDFError(path, f"joint limits given for {missing}, which are not leg joints "
                              f"(leg joints: {sorted(leg_names)})")
    given, problems, unlimited_joints = [], [], []
    for j in (j for leg in legs for j in leg):
        name, limit = j.get("name"), j.find("limit")
        unlimited = (j.get("type") == "continuous" or limit is None
                     or limit.get("lower") is None or limit.get("upper") is None)
        if name in per_joint or (unlimited and default is not None):
            lo, hi = per_joint.get(name, default)
            if limit is None:
                limit = ET.SubElement(j, "limit")
            limit.set("lower", repr(lo))
            limit.set("upper", repr(hi))
            if j.get("type") == "continuous":
                j.set("type", "revolute")
            given.append((name, f"{where}" + (" (the URDF has none)" if unlimited else "")))
        elif unlimited:
            unlimited_joints.append(j)
            continue
        lo, hi = float(limit.get("lower")), float(limit.get("upper"))
        if not lo < hi:
            problems.append(f"joint '{name}' <limit>: lower={limit.get('lower')} is not below upper={limit.get('upper')}")
        effort = limit.get("effort")
        if effort is None:
            problems.append(f"joint '{name}' <limit> has no effort (an actuated leg joint needs one); {EFFORT_HELP}")
        elif not float(effort) > 0:
            problems.append(f"joint '{name}' <limit>: effort={effort!r} must be > 0 (an actuated leg joint)")
        velocity = limit.get("velocity")
        if velocity is None or not float(velocity) > 0:
            problems.append(f"joint '{name}' <limit>: velocity={velocity!r} must be > 0 (an actuated leg joint)")
    if unlimited_joints:
        kinds = ", ".join(sorted({j.get("type") for j in unlimited_joints}))
        names = [j.get("name") for j in unlimited_joints]
        problems.insert(0, f"joint '{names[0]}' has no position limits ({kinds}); {LIMITS_HELP}" if len(names) == 1 else
                        f"{len(names)} joints have no position limits ({some_names(names)}; {kinds}); {LIMITS_HELP}")
    if problems:
        raise URDFError(path, problems)
    return tuple(given), bool(given)


def parse_effort(text: str | None):
    """The --effort option: a number (N m or N) or a TOML file's path."""
    return parse_joint_limits(text)


def parse_joint_limits(text: str | None):
    """The --joint-limits option: a number (rad) or a TOML file's path."""
    if not text:
        return None
    try:
        return float(text)
    except ValueError:
        return Path(text)
