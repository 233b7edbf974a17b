#!/usr/bin/env python3
"""Check robot_side/assets/kubi_desk.xml in MuJoCo 3.17 against kubi's Rust kinematics and camera
model (the numbers `cargo run -p kubi-robot --example scene_reference` prints).

Checks, each printed as one line of JSON and collected in <out>/report.json:
  fk        flange and TCP sites vs kinematics::forward / Ur5::fk_world for 102 joint vectors
  cameras   cam_left/cam_right poses and intrinsics vs scene::camera_pose / Intrinsics::zed_mini
  hold      the arm holding home and a stretched pose under gravity (with and without gravcomp)
  track     a 2 s joint-space move home -> far pre-grasp: TCP tracking error and settling
  neck      a step of the neck targets from rest: time to within 5 mrad
  grasp     a scripted pick (open, approach from above, close, lift) at every grid position,
            then a place on the plate: lift height, slip of the apple in the gripper
  markers   magenta marker spheres rendered, centroids vs kubi's pinhole projection
  view      the apple rendered at every grid position at the neck's rest pose: touches the
            image border (out of view) vs scene::out_of_view
and renders both eyes at the rest pose (PNG) into <out>, plus the left view with the grid drawn.

Usage (scratch venv, not part of the build; see docs/simulation.md):
  python3 -m venv /tmp/mjvenv && /tmp/mjvenv/bin/pip install mujoco==3.17.0 numpy pillow
  cargo run -p kubi-robot --example scene_reference > /tmp/scene_reference.json
  MUJOCO_GL=egl /tmp/mjvenv/bin/python robot_side/tools/mujoco_check.py /tmp/scene_reference.json \
      --out /tmp/kubi_check
"""

import argparse
import json
import math
import os
import sys
import time

import mujoco
import numpy as np
from PIL import Image

HERE = os.path.dirname(os.path.abspath(__file__))
DEFAULT_XML = os.path.join(HERE, "..", "assets", "kubi_desk.xml")
ARM = ["shoulder_pan", "shoulder_lift", "elbow", "wrist_1", "wrist_2", "wrist_3"]
FLIP = np.diag([1.0, -1.0, -1.0])  # MuJoCo camera frame (x right, y up, z back) -> optical


def quat_mat(q):
    m = np.zeros(9)
    mujoco.mju_quat2Mat(m, np.asarray(q, float))
    return m.reshape(3, 3)


def rot_err(a, b):
    """Rotation angle between two rotation matrices, accurate near zero (chord formula)."""
    chord = np.linalg.norm(a - b) / (2.0 * math.sqrt(2.0))
    return 2.0 * math.asin(min(chord, 1.0))


class Scene:
    def __init__(self, model):
        self.m = model
        self.arm_q = [model.jnt_qposadr[model.joint(n).id] for n in ARM]
        self.arm_v = [model.jnt_dofadr[model.joint(n).id] for n in ARM]
        self.arm_u = [model.actuator(n).id for n in ARM]
        self.grip_u = model.actuator("gripper").id
        self.finger_q = model.jnt_qposadr[model.joint("finger_left").id]
        self.apple_q = model.jnt_qposadr[model.joint("apple_free").id]
        self.apple_v = model.jnt_dofadr[model.joint("apple_free").id]
        self.apple_b = model.body("apple").id
        self.apple_g = model.geom("apple").id
        self.tcp = model.site("tcp").id
        self.flange = model.site("flange").id
        self.key = model.key("home").id

    def reset(self, d):
        mujoco.mj_resetDataKeyframe(self.m, d, self.key)
        mujoco.mj_forward(self.m, d)

    def set_arm(self, d, q, ctrl=True):
        d.qpos[self.arm_q] = q
        d.qvel[self.arm_v] = 0.0
        if ctrl:
            d.ctrl[self.arm_u] = q

    def set_apple(self, d, p):
        d.qpos[self.apple_q:self.apple_q + 7] = [p[0], p[1], p[2], 1, 0, 0, 0]
        d.qvel[self.apple_v:self.apple_v + 6] = 0.0

    def tcp_pose(self, d):
        return d.site_xpos[self.tcp].copy(), d.site_xmat[self.tcp].reshape(3, 3).copy()


def check_fk(sc, ref):
    d = mujoco.MjData(sc.m)
    sc.reset(d)
    worst = {"flange_pos_m": 0.0, "flange_rot_rad": 0.0, "tcp_pos_m": 0.0, "tcp_rot_rad": 0.0}
    for e in ref["fk"]:
        sc.set_arm(d, e["q"], ctrl=False)
        mujoco.mj_kinematics(sc.m, d)
        for site, key in ((sc.flange, "flange"), (sc.tcp, "tcp")):
            p = d.site_xpos[site]
            r = d.site_xmat[site].reshape(3, 3)
            worst[key + "_pos_m"] = max(worst[key + "_pos_m"], float(np.linalg.norm(p - e[key]["pos"])))
            worst[key + "_rot_rad"] = max(worst[key + "_rot_rad"], rot_err(r, quat_mat(e[key]["quat_wxyz"])))
    worst["joint_vectors"] = len(ref["fk"])
    return worst


def check_cameras(sc, ref):
    m = sc.m
    d = mujoco.MjData(m)
    sc.reset(d)
    out = {}
    for cam_ref in ref["cameras"]:
        name = "cam_" + cam_ref["eye"].lower()
        cid = m.camera(name).id
        pos = d.cam_xpos[cid]
        optical = d.cam_xmat[cid].reshape(3, 3) @ FLIP
        w, h = m.cam_resolution[cid]
        sw, sh = m.cam_sensorsize[cid]
        fxl, fyl, pxl, pyl = m.cam_intrinsic[cid]
        fx, fy = fxl * w / sw, fyl * h / sh
        cx, cy = w / 2 - pxl * w / sw, h / 2 - pyl * h / sh
        out[name] = {
            "pos_err_m": float(np.linalg.norm(pos - cam_ref["optical"]["pos"])),
            "rot_err_rad": rot_err(optical, quat_mat(cam_ref["optical"]["quat_wxyz"])),
            "intrinsics_err_px": float(np.max(np.abs(np.array([fx, fy, cx, cy]) - ref["intrinsics_1280x720"]))),
        }
    return out


def hold(sc, q, seconds=5.0, gravcomp=True):
    m = sc.m
    saved = m.body_gravcomp.copy()
    if not gravcomp:
        m.body_gravcomp[:] = 0.0
    d = mujoco.MjData(m)
    sc.reset(d)
    sc.set_apple(d, [2.0, 0.0, 0.05])  # out of the way
    sc.set_arm(d, q)
    mujoco.mj_forward(m, d)
    p0, _ = sc.tcp_pose(d)
    worst_q, worst_p = 0.0, 0.0
    for i in range(int(seconds / m.opt.timestep)):
        mujoco.mj_step(m, d)
        if i * m.opt.timestep > seconds - 1.0:
            worst_q = max(worst_q, float(np.max(np.abs(d.qpos[sc.arm_q] - q))))
            worst_p = max(worst_p, float(np.linalg.norm(d.site_xpos[sc.tcp] - p0)))
    m.body_gravcomp[:] = saved
    return {"joint_err_rad": worst_q, "tcp_drift_m": worst_p}


def tracking(sc, ref):
    """Joint-space linear move over 2 s, then hold: TCP error against the commanded joints' FK."""
    m = sc.m
    d = mujoco.MjData(m)
    sc.reset(d)
    sc.set_apple(d, [2.0, 0.0, 0.05])
    q0 = np.array(ref["home_q"])
    q1 = np.array(ref["picks"][-6]["pre"])  # far row, centre line
    sd = mujoco.MjData(m)
    dt = m.opt.timestep
    worst_move, settle, t = 0.0, None, 0.0
    T = 2.0
    for i in range(int(3.0 / dt)):
        t = (i + 1) * dt
        s = min(t / T, 1.0)
        s = 3 * s * s - 2 * s * s * s  # smooth start and stop
        qc = q0 + (q1 - q0) * s
        d.ctrl[sc.arm_u] = qc
        mujoco.mj_step(m, d)
        # Where the commanded joints would put the TCP.
        sd.qpos[:] = d.qpos
        sd.qpos[sc.arm_q] = qc
        mujoco.mj_kinematics(m, sd)
        err = float(np.linalg.norm(d.site_xpos[sc.tcp] - sd.site_xpos[sc.tcp]))
        if t <= T:
            worst_move = max(worst_move, err)
        elif err < 1e-3 and settle is None:
            settle = t - T
        elif err >= 1e-3:
            settle = None
    return {"max_tcp_lag_during_move_m": worst_move, "settle_to_1mm_after_move_s": settle,
            "final_tcp_err_m": err}


def neck_step(sc, ref, dyaw=0.3, dpitch=0.2):
    """Neck target stepped from rest by (dyaw, dpitch): time until both are within 0.005 rad."""
    m = sc.m
    d = mujoco.MjData(m)
    sc.reset(d)
    qy = m.jnt_qposadr[m.joint("neck_yaw").id]
    qp = m.jnt_qposadr[m.joint("neck_pitch").id]
    target = np.array([ref["neck_rest"][0] + dyaw, ref["neck_rest"][1] + dpitch])
    d.ctrl[m.actuator("neck_yaw").id] = target[0]
    d.ctrl[m.actuator("neck_pitch").id] = target[1]
    reached, overshoot = None, 0.0
    for i in range(int(1.5 / m.opt.timestep)):
        mujoco.mj_step(m, d)
        err = np.array([d.qpos[qy], d.qpos[qp]]) - target
        overshoot = max(overshoot, float(np.max(err * np.sign([dyaw, dpitch]))))
        if np.max(np.abs(err)) < 0.005 and reached is None:
            reached = (i + 1) * m.opt.timestep
    return {"step_rad": [dyaw, dpitch], "within_5mrad_s": reached, "overshoot_rad": overshoot,
            "final_err_rad": float(np.max(np.abs(err)))}


def run_pick(sc, ref, index):
    m = sc.m
    d = mujoco.MjData(m)
    sc.reset(d)
    g = ref["grid"][index]
    plan = ref["picks"][index]
    apple0 = np.array([g["x"], g["y"], 0.72 + 0.035])
    sc.set_apple(d, apple0)
    mujoco.mj_forward(m, d)
    dt = m.opt.timestep
    for _ in range(int(0.5 / dt)):  # let the apple settle on the cloth
        mujoco.mj_step(m, d)
    z_rest = float(d.xpos[sc.apple_b][2])
    q = np.array(ref["home_q"])
    grip = 0.0
    rec = {}
    hand = {m.geom(n).id for n in ("pad_left", "pad_right", "finger_left", "finger_right")}
    robot = {i for i in range(m.ngeom) if m.geom_contype[i] == 2}
    bumps = set()

    def step():
        mujoco.mj_step(m, d)
        for c in d.contact[:d.ncon]:
            g1, g2 = int(c.geom1), int(c.geom2)
            if (g1 in robot) != (g2 in robot) and not ({g1, g2} & hand and sc.apple_g in (g1, g2)):
                bumps.add(tuple(sorted((m.geom(g1).name, m.geom(g2).name))))

    def move(q_to, seconds, grip_to=None):
        nonlocal q, grip
        q_from, g_from = q.copy(), grip
        q_to = np.array(q_to)
        n = int(seconds / dt)
        for i in range(n):
            s = (i + 1) / n
            s = 3 * s * s - 2 * s * s * s
            d.ctrl[sc.arm_u] = q_from + (q_to - q_from) * s
            if grip_to is not None:
                d.ctrl[sc.grip_u] = g_from + (grip_to - g_from) * s
            step()
        q = q_to
        if grip_to is not None:
            grip = grip_to

    def wait(seconds):
        for _ in range(int(seconds / dt)):
            step()

    def apple_in_tcp():
        p, r = sc.tcp_pose(d)
        return r.T @ (d.xpos[sc.apple_b] - p)

    move(plan["pre"], 2.0)
    wait(0.3)
    move(plan["grasp"], 1.5)
    wait(0.3)
    rec["apple_moved_by_approach_m"] = float(np.linalg.norm(d.xpos[sc.apple_b][:2] - apple0[:2]))
    move(q, 0.4, grip_to=0.045)  # close
    wait(0.6)
    rec["finger_travel_m"] = float(d.qpos[sc.finger_q])
    a_closed = apple_in_tcp()
    move(plan["lift"], 1.5)
    wait(1.0)
    a_lifted = apple_in_tcp()
    rec["lift_m"] = float(d.xpos[sc.apple_b][2] - z_rest)
    rec["slip_during_lift_m"] = float(np.linalg.norm(a_lifted - a_closed))
    move(plan["above_plate"], 2.5)
    move(plan["place"], 1.5)
    rec["slip_during_carry_m"] = float(np.linalg.norm(apple_in_tcp() - a_closed))
    move(q, 0.4, grip_to=0.0)  # open
    wait(0.3)
    move(plan["above_plate"], 1.0)
    wait(1.0)
    a = d.xpos[sc.apple_b]
    plate = m.body("plate").id
    rec["on_plate_offset_m"] = float(np.linalg.norm(a[:2] - d.xpos[plate][:2]))
    rec["apple_z_on_plate_m"] = float(a[2])
    rec["robot_contacts_other_than_fingers_on_apple"] = sorted(bumps)
    return rec


def render(model, d, cam, width, height):
    r = mujoco.Renderer(model, height, width)
    r.update_scene(d, camera=cam)
    img = r.render().copy()
    r.close()
    return img


def rest_views(sc, out):
    d = mujoco.MjData(sc.m)
    sc.reset(d)
    files = []
    for cam in ("cam_left", "cam_right"):
        for (w, h) in ((1280, 720), (640, 360)):
            img = render(sc.m, d, cam, w, h)
            f = os.path.join(out, f"rest_{cam}_{w}x{h}.png")
            Image.fromarray(img).save(f, optimize=True)
            files.append(f)
    return files


def grid_overlay(out, ref):
    """The 640x360 left rest view with the evaluation grid drawn from kubi's projection:
    green = in view, orange = out of view (centre drawn even below the image edge, clipped),
    grey cross = excluded (under the arm at home)."""
    from PIL import ImageDraw
    img = Image.open(os.path.join(out, "rest_cam_left_640x360.png")).convert("RGB")
    draw = ImageDraw.Draw(img)
    for g in ref["grid"]:
        u, v = g["left_px_640x360"]
        colour = (60, 230, 60) if g["in_view_at_rest"] else (255, 150, 0)
        draw.ellipse([u - 5, v - 7, u + 5, v + 7], outline=colour, width=2)
    for g in ref["excluded"]:
        u, v = g["left_px_640x360"]
        draw.line([u - 5, v - 5, u + 5, v + 5], fill=(200, 200, 200), width=2)
        draw.line([u - 5, v + 5, u + 5, v - 5], fill=(200, 200, 200), width=2)
    f = os.path.join(out, "rest_view_left_grid.png")
    img.save(f, optimize=True)
    return f


def markers(xml_text, ref, out, radius=0.005):
    bodies = "".join(
        f'<body name="marker{i}" pos="{p[0]} {p[1]} {p[2]}"><geom type="sphere" size="{radius}" '
        f'rgba="1 0 1 1" material="marker" contype="0" conaffinity="0"/></body>'
        for i, p in enumerate(mk["world"] for mk in ref["markers"]))
    text = xml_text.replace("</worldbody>", bodies + "</worldbody>")
    text = text.replace("</asset>", '<material name="marker" rgba="1 0 1 1" emission="1" specular="0"/></asset>')
    m = mujoco.MjModel.from_xml_string(text)
    sc = Scene(m)
    d = mujoco.MjData(m)
    sc.reset(d)
    sc.set_apple(d, [2.0, 0.0, 0.05])
    mujoco.mj_forward(m, d)
    errors = {}
    for eye in ("Left", "Right"):
        for (w, h) in ((1280, 720), (640, 360)):
            img = render(m, d, "cam_" + eye.lower(), w, h).astype(int)
            mask = (img[..., 0] > 180) & (img[..., 1] < 90) & (img[..., 2] > 180)
            if eye == "Left" and w == 1280:
                Image.fromarray(render(m, d, "cam_left", w, h)).save(os.path.join(out, "markers_left_1280x720.png"))
            errs = []
            for mk in ref["markers"]:
                u, v = mk["pixels"][f"{eye}_{w}x{h}"]
                win = int(max(12, 0.05 * w))
                u0, u1 = max(0, int(u) - win), min(w, int(u) + win)
                v0, v1 = max(0, int(v) - win), min(h, int(v) + win)
                ys, xs = np.nonzero(mask[v0:v1, u0:u1])
                if len(xs) == 0:
                    errs.append(None)
                    continue
                cu = float(np.mean(xs + u0 + 0.5))
                cv = float(np.mean(ys + v0 + 0.5))
                errs.append(math.hypot(cu - u, cv - v))
            errors[f"{eye}_{w}x{h}"] = {
                "max_px": max(e for e in errs if e is not None) if any(e is not None for e in errs) else None,
                "mean_px": float(np.mean([e for e in errs if e is not None])) if any(e is not None for e in errs) else None,
                "missing": sum(e is None for e in errs),
            }
    return errors


def view(sc, ref, w=640, h=360):
    m = sc.m
    d = mujoco.MjData(m)
    sc.reset(d)
    rend = mujoco.Renderer(m, h, w)
    disagree, rows = [], []
    for i, g in enumerate(ref["grid"]):
        sc.set_apple(d, [g["x"], g["y"], 0.72 + 0.035])
        mujoco.mj_forward(m, d)
        partial = False
        pixels = []
        for cam in ("cam_left", "cam_right"):
            rend.update_scene(d, camera=cam)
            img = rend.render().astype(int)
            red = (img[..., 0] > 120) & (img[..., 0] > 2 * img[..., 1]) & (img[..., 0] > 2 * img[..., 2])
            pixels.append(int(red.sum()))
            border = red[0, :].any() or red[-1, :].any() or red[:, 0].any() or red[:, -1].any()
            partial = partial or border or red.sum() == 0
        in_view = not partial
        rows.append((g["row"], g["column"], in_view, pixels))
        if in_view != g["in_view_at_rest"]:
            disagree.append((g["row"], g["column"], in_view, g["in_view_at_rest"]))
    rend.close()
    return {
        "out_of_view_rendered": [(r, c) for r, c, iv, _ in rows if not iv],
        "disagreements_with_rust": disagree,
        "min_red_pixels_in_view": min(min(p) for _, _, iv, p in rows if iv),
    }


def main():
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("reference", help="JSON from `cargo run -p kubi-robot --example scene_reference`")
    ap.add_argument("--xml", default=DEFAULT_XML)
    ap.add_argument("--out", default="/tmp/kubi_check")
    ap.add_argument("--skip-render", action="store_true")
    args = ap.parse_args()
    os.makedirs(args.out, exist_ok=True)
    ref = json.load(open(args.reference))
    xml_text = open(args.xml).read()
    model = mujoco.MjModel.from_xml_path(args.xml)
    sc = Scene(model)
    report = {"mujoco": mujoco.__version__}

    def emit(key, value):
        report[key] = value
        print(json.dumps({key: value}), flush=True)

    emit("fk", check_fk(sc, ref))
    emit("cameras", check_cameras(sc, ref))
    far_lift = ref["picks"][-6]["lift"]
    emit("hold", {
        "home": hold(sc, np.array(ref["home_q"])),
        "far_lift": hold(sc, np.array(far_lift)),
        "far_lift_without_gravcomp": hold(sc, np.array(far_lift), gravcomp=False),
    })
    emit("track", tracking(sc, ref))
    emit("neck", neck_step(sc, ref))
    t0 = time.time()
    picks = [run_pick(sc, ref, i) for i in range(len(ref["grid"]))]
    keys = [k for k, v in picks[0].items() if isinstance(v, float)]
    summary = {k: {"min": min(p[k] for p in picks), "max": max(p[k] for p in picks)} for k in keys}
    summary["robot_contacts_other_than_fingers_on_apple"] = sorted(
        {tuple(b) for p in picks for b in p["robot_contacts_other_than_fingers_on_apple"]})
    summary["lifted_over_15cm"] = sum(p["lift_m"] > 0.15 for p in picks)
    summary["placed_on_plate"] = sum(p["on_plate_offset_m"] < 0.08 and p["apple_z_on_plate_m"] < 0.80 for p in picks)
    summary["positions"] = len(picks)
    summary["wall_s"] = round(time.time() - t0, 1)
    emit("grasp", summary)
    emit("grasp_centre_position", picks[20])
    if not args.skip_render:
        emit("rest_views", rest_views(sc, args.out) + [grid_overlay(args.out, ref)])
        emit("markers", markers(xml_text, ref, args.out))
        emit("view", view(sc, ref))
    with open(os.path.join(args.out, "report.json"), "w") as f:
        json.dump(report, f, indent=2)
    return 0


if __name__ == "__main__":
    sys.exit(main())
