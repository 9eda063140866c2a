"""The poses of a traversal: the INS (or RTK) solutions or the chained VO of its CSV files,
interpolated at the image times; and the INS and VO files written from the simulator's poses."""

import math

import numpy as np

from core import frames
from core.errors import DataError
from core.files import write_text

from .sdk import (
    INS_COLUMNS,
    RTK_COLUMNS,
    VO_COLUMNS,
    num,
    parse_ins,
    parse_rtk,
    parse_vo,
    read_csv,
)

ORIGIN_GRID = 100_000.0  # default world origin: the 100 km UTM square of the first pose


def read_absolute_poses(folder, source, timestamps, origin, outside):
    """(G_world_ins at each image time, origin): the poses of gps/ins.csv (source "ins") or
    rtk.csv ("rtk") in local NED metres about `origin` (UTM northing, easting, down; None: the
    UTM square of the first pose, returned). `outside` as frames.interpolate_poses takes it."""
    if source == "ins":
        path = folder / "gps" / "ins.csv"
        rows = read_csv(path, INS_COLUMNS, parse_ins)
    else:
        path = next(
            (p for p in (folder / "rtk.csv", folder / "gps" / "rtk.csv") if p.is_file()),
            folder / "rtk.csv",
        )
        rows = read_csv(path, RTK_COLUMNS, parse_rtk, exact_header=False)
    rows = np.array(rows, dtype=object)
    t = rows[:, 0].astype(np.int64)
    v = rows[:, 1:].astype(np.float64)
    if origin is None:
        origin = np.array(
            [
                math.floor(v[0, 0] / ORIGIN_GRID) * ORIGIN_GRID,
                math.floor(v[0, 1] / ORIGIN_GRID) * ORIGIN_GRID,
                0.0,
            ]
        )
    v[:, :3] -= origin
    keep = np.concatenate([[True], np.diff(t) > 0])  # repeated samples would divide 0 by 0
    if np.any(np.diff(t[keep]) < 0):
        i = int(np.argmax(np.diff(t) < 0))
        raise DataError(path, "timestamps go backwards", line=i + 3)
    P = np.stack([frames.build_se3(r) for r in v[keep]])
    try:
        G_world_sensor = frames.interpolate_poses(t[keep], P, timestamps, outside, source=str(path))
    except ValueError as e:
        raise DataError(path, f"{e} (stereo.timestamps needs poses there)") from None
    return G_world_sensor, origin


def read_vo_poses(folder, timestamps, outside):
    """The relative VO poses of vo/vo.csv chained (abs = abs_prev @ rel, indexed by source
    time) and interpolated at the image times, relative to the first image's."""
    path = folder / "vo" / "vo.csv"
    rows = read_csv(path, VO_COLUMNS, parse_vo)
    t = [rows[0][1]]
    P = [np.eye(4)]
    for src, _dst, *xyzrpy in rows:
        t.append(src)
        P.append(P[-1] @ frames.build_se3(xyzrpy))
    try:
        rel = frames.interpolate_poses(t, np.stack(P), timestamps, outside, source=str(path))
    except ValueError as e:
        raise DataError(path, str(e)) from None
    return frames.invert_se3(rel[0]) @ rel


def write_pose_files(folder, timestamps, V, origin, utm_zone):
    """gps/ins.csv and vo/vo.csv of vehicle poses V (N x 4 x 4, world NED about `origin`) at
    `timestamps`; velocities from the poses' differences."""
    t = np.asarray(timestamps, dtype=np.int64)
    pos = V[:, :3, 3]
    if len(t) > 1:
        vel = np.gradient(pos, t / frames.US_PER_S, axis=0)
    else:
        vel = np.zeros_like(pos)
    ins = [",".join(INS_COLUMNS)]
    for ts, Vi, vi in zip(t, V, vel):
        x, y, z, roll, pitch, yaw = frames.se3_to_xyzrpy(Vi)
        north, east, down = frames.world_to_utm((x, y, z), origin)
        lat, lon = frames.utm_to_latlon(north, east, utm_zone)
        ins.append(
            ",".join(
                [
                    str(ts),
                    "INS_SOLUTION_GOOD",
                    *map(num, (lat, lon, -down, north, east, down)),
                    utm_zone,
                    *map(num, vi),
                    *map(num, (roll, pitch, yaw)),
                ]
            )
        )
    vo = [",".join(VO_COLUMNS)]
    for i in range(1, len(t)):  # source = the newer frame, expressed in the previous one
        rel = frames.invert_se3(V[i - 1]) @ V[i]
        vo.append(",".join([str(t[i]), str(t[i - 1]), *map(num, frames.se3_to_xyzrpy(rel))]))
    write_text(folder / "gps" / "ins.csv", "\n".join(ins) + "\n")
    write_text(folder / "vo" / "vo.csv", "\n".join(vo) + "\n")
