#!/usr/bin/env python3
"""The OpenCV-Python reference pipeline that issue 6's 20 × target is measured against.

One `robocal-session/1` session (docs/session-format.md), calibrated the way a careful
OpenCV/NumPy/SciPy user would: `findCirclesGrid` on every board image (the marker circles
fix its orientation), `calibrateCamera` (k1, k2, p1, p2; k3 fixed at 0), the stripe of each
pose in NumPy (ambient removed by the median ratio, a centroid around each profile's peak),
back-projected onto that pose's board plane and fitted with a plane by SVD,
`calibrateRobotWorldHandEye` for X and Z, the scan frames' stripes through the laser plane
into the base frame, and a SciPy least-squares sphere. It prints what it found as one line of
JSON; it never reads truth.yaml. It was checked on `paper` sessions, the issue's; on `wide`
the calibration holds but the ball is too small a part of the scan's cloud for this simple
consensus, and the script stops there with an error.

    python3 pipeline/benches/opencv_reference.py SESSION_DIR

Time it process to process beside `robocal calibrate SESSION_DIR --json` (docs/performance.md,
"The reference timed beside robocal"). Needs opencv-python-headless, numpy, scipy and pyyaml.
"""
import csv
import json
import sys
from pathlib import Path

import cv2
import numpy as np
import yaml
from scipy.optimize import least_squares


def dh_flange(dh, joints_deg):
    """T_base<-flange from the standard DH table and the encoder readings (degrees)."""
    t = np.eye(4)
    for row, enc in zip(dh, joints_deg):
        th = np.radians(enc - row["theta0_deg"])
        al = np.radians(row["alpha_deg"])
        ct, st, ca, sa = np.cos(th), np.sin(th), np.cos(al), np.sin(al)
        a = np.array([
            [ct, -st * ca, st * sa, row["a_mm"] * ct],
            [st, ct * ca, -ct * sa, row["a_mm"] * st],
            [0.0, sa, ca, row["d_mm"]],
            [0.0, 0.0, 0.0, 1.0],
        ])
        t = t @ a
    return t


def read_rows(path):
    with open(path, newline="") as f:
        return list(csv.DictReader(f))


def gray(path):
    img = cv2.imread(str(path), cv2.IMREAD_UNCHANGED)
    if img is None:
        raise SystemExit(f"{path}: cannot be read")
    if img.ndim == 3:
        img = cv2.cvtColor(img, cv2.COLOR_BGR2GRAY)
    return img.astype(np.float32)


def circles(img8, rows, cols, markers):
    """The grid's centres in row-major order, oriented so that the larger marker circles sit at
    their cells; None if the grid is not found."""
    ok, c = cv2.findCirclesGrid(img8, (cols, rows), flags=cv2.CALIB_CB_SYMMETRIC_GRID)
    if not ok:
        return None
    grid = c.reshape(rows, cols, 2)
    # Each grid point's blob size; of the four readings of the grid (as found, rows reversed,
    # columns reversed, both), the one whose marker cells hold the largest blobs.
    blobs = cv2.SimpleBlobDetector_create().detect(img8)
    pts = np.array([k.pt for k in blobs])
    size = np.array([k.size for k in blobs])
    nearest = ((grid.reshape(-1, 1, 2) - pts[None]) ** 2).sum(2).argmin(1)
    sizes = size[nearest].reshape(rows, cols)
    cells = tuple(np.array(markers).T)
    flips = [(slice(None), slice(None)), (slice(None, None, -1), slice(None)),
             (slice(None), slice(None, None, -1)), (slice(None, None, -1), slice(None, None, -1))]
    flip = max(flips, key=lambda f: sizes[f][cells].sum())
    grid = grid[flip]
    return np.ascontiguousarray(grid).reshape(-1, 1, 2).astype(np.float32)


def stripe_points(laser, min_fraction=0.3, half=4):
    """Sub-pixel stripe centres (u, v) of a laser image with the ambient light removed."""
    top = laser.max()
    v, u = np.nonzero(laser > 0.5 * top)
    if len(u) < 10:
        return np.empty((0, 2))
    cov = np.cov(np.vstack([u, v]))
    along_rows = abs(cov[1, 1]) > abs(cov[0, 0])  # a steep stripe: one profile per row
    img = laser if along_rows else laser.T
    peak = img.argmax(axis=1)
    lines = np.arange(img.shape[0])
    keep = img[lines, peak] > min_fraction * top
    lines, peak = lines[keep], peak[keep]
    offs = np.arange(-half, half + 1)
    idx = np.clip(peak[:, None] + offs[None, :], 0, img.shape[1] - 1)
    w = np.clip(img[lines[:, None], idx], 0, None)
    pos = (w * idx).sum(1) / np.maximum(w.sum(1), 1e-12)
    if along_rows:
        return np.column_stack([pos, lines])
    return np.column_stack([lines, pos])


def rays(pts, k, dist):
    n = cv2.undistortPoints(pts.reshape(-1, 1, 2).astype(np.float64), k, dist).reshape(-1, 2)
    return np.column_stack([n, np.ones(len(n))])


def main(session):
    session = Path(session)
    meta_path = session / "session.yaml"
    try:
        meta = yaml.safe_load(meta_path.read_text())
    except (OSError, yaml.YAMLError) as e:
        raise SystemExit(f"{meta_path}: {e}")
    for key in ("robot", "target", "reference"):
        if key not in meta:
            raise SystemExit(f"{meta_path}: no `{key}`: the reference needs a robot and a scan")
    if "dh" not in meta["robot"]:
        raise SystemExit(f"{meta_path}: no `robot.dh`; the reference reads joint columns only")
    rows_n, cols_n = meta["target"]["rows"], meta["target"]["cols"]
    pitch = meta["target"]["pitch_mm"]
    size = (meta["camera"]["width"], meta["camera"]["height"])
    dh = meta["robot"]["dh"]
    joints = [f"j{i}_deg" for i in range(1, 7)]

    poses = read_rows(session / "poses.csv")
    obj = np.zeros((rows_n * cols_n, 3), np.float32)
    obj[:, :2] = np.mgrid[0:cols_n, 0:rows_n].T.reshape(-1, 2) * pitch
    views, boards, flanges = [], [], []
    for p in poses:
        board = gray(session / p["board_image"])
        scale = 255.0 / max(float(board.max()), 1.0)
        img8 = np.clip(board * scale, 0, 255).astype(np.uint8)
        if meta["target"].get("polarity") == "light_on_dark":
            img8 = 255 - img8  # the blob detector looks for dark circles
        found = circles(img8, rows_n, cols_n, meta["target"]["markers"]["cells"])
        if found is None:
            continue
        views.append(found)
        boards.append((board, session / p["stripe_image"]))
        flanges.append(dh_flange(dh, [float(p[j]) for j in joints]))
    if len(views) < 3:
        raise SystemExit(f"{session}: circles found in {len(views)} poses, 3 needed")

    rms, k, dist, rvecs, tvecs = cv2.calibrateCamera(
        [obj] * len(views), views, size, None, None, flags=cv2.CALIB_FIX_K3
    )
    rot_cam_world = [cv2.Rodrigues(r)[0] for r in rvecs]
    t_cam_world = [t.reshape(3) for t in tvecs]

    # The laser plane: each pose's stripe on its board plane, all fitted by SVD.
    plane_pts = []
    for (board, stripe_path), rot, t in zip(boards, rot_cam_world, t_cam_world):
        stripe = gray(stripe_path)
        lit = board[::3, ::3] > 0.1 * board.max()
        ratio = np.median(stripe[::3, ::3][lit] / board[::3, ::3][lit])
        laser = stripe - ratio * board
        r = rays(stripe_points(laser), k, dist)
        n = rot[:, 2]
        s = (n @ t) / (r @ n)
        plane_pts.append(r * s[:, None])
    plane_pts = np.vstack(plane_pts)
    centre = plane_pts.mean(0)
    normal = np.linalg.svd(plane_pts - centre, full_matrices=False)[2][2]
    d = -normal @ centre
    if d > 0:
        normal, d = -normal, -d

    # X = T_H<-C and Z = T_B<-W.
    base2gripper = [np.linalg.inv(f) for f in flanges]
    r_bw, t_bw, r_gc, t_gc = cv2.calibrateRobotWorldHandEye(
        rot_cam_world,
        [t.reshape(3, 1) for t in t_cam_world],
        [b[:3, :3] for b in base2gripper],
        [b[:3, 3].reshape(3, 1) for b in base2gripper],
    )
    cam_flange = np.eye(4)
    cam_flange[:3, :3], cam_flange[:3, 3] = r_gc, t_gc.reshape(3)
    x = np.linalg.inv(cam_flange)

    # The scan: stripe centres through the laser plane, into the base frame.
    cloud = []
    for f in read_rows(session / "scan.csv"):
        frame = gray(session / f["image"])
        r = rays(stripe_points(frame), k, dist)
        p_cam = r * (-d / (r @ normal))[:, None]
        t_base_cam = dh_flange(dh, [float(f[j]) for j in joints]) @ x
        cloud.append(p_cam @ t_base_cam[:3, :3].T + t_base_cam[:3, 3])
    cloud = np.vstack(cloud)

    # The sphere: the scan also crosses the table, so a consensus of 4-point spheres near the
    # certified diameter picks the ball's points first, then the geometric least-squares fit.
    radius = meta["reference"]["diameter_mm"] / 2
    rng = np.random.default_rng(1)
    sub = cloud[:: max(1, len(cloud) // 3000)]  # candidates are counted on a sample
    best, best_count = None, -1
    for _ in range(2000):
        q = sub[rng.choice(len(sub), 4, replace=False)]
        a = np.column_stack([2 * q, np.ones(4)])
        try:
            sol = np.linalg.solve(a, (q**2).sum(1))
        except np.linalg.LinAlgError:
            continue
        c = sol[:3]
        r = np.sqrt(max(sol[3] + c @ c, 0.0))
        if abs(r - radius) > 1.0:
            continue
        count = int((np.abs(np.linalg.norm(sub - c, axis=1) - r) < 0.2).sum())
        if count > best_count:
            best, best_count = np.append(c, r), count
    if best is None:
        raise SystemExit(f"{session}: no sphere near the certified diameter in the scan")
    inliers = cloud[np.abs(np.linalg.norm(cloud - best[:3], axis=1) - best[3]) < 0.3]
    fit = least_squares(
        lambda q: np.linalg.norm(inliers - q[:3], axis=1) - q[3], best, loss="soft_l1", f_scale=0.05
    )
    if abs(fit.x[3] - radius) > 1.0:
        raise SystemExit(
            f"{session}: the sphere fit's diameter is {2 * fit.x[3]:.3f} mm against the certified "
            f"{2 * radius:.4f} mm: the ball was not found in the scan"
        )
    print(json.dumps({
        "session": str(session),
        "views": len(views),
        "reprojection_rms_px": rms,
        "intrinsics": {
            "fu": k[0, 0], "fv": k[1, 1], "u0": k[0, 2], "v0": k[1, 2],
            "k1_k2_p1_p2": dist.ravel()[:4].tolist(),
        },
        "laser_plane": {"normal": normal.tolist(), "d_mm": d},
        "hand_eye_t_mm": x[:3, 3].tolist(),
        "robot_world_t_mm": (-r_bw.T @ t_bw.reshape(3)).tolist(),
        "points": len(cloud),
        "sphere_points": len(inliers),
        "sphere": {"centre_mm": fit.x[:3].tolist(), "diameter_mm": 2 * fit.x[3]},
    }))


if __name__ == "__main__":
    if len(sys.argv) != 2:
        raise SystemExit(__doc__)
    main(sys.argv[1])
