"""Tests of kubi_train: the crop side of an image width, Eq. 1–2 and crops at the borders (the
same table and cases as the Rust tests in models/src/crop.rs and gaze.rs), the networks on small
crops, chunk targets, and a few-step training run that exports and
verifies ONNX. Needs the train venv (`cargo xtask setup --train`); run from models/train:
``.venv/bin/python -m unittest discover -s tests -v``.
"""

import json
import math
import tempfile
import unittest

import numpy as np

from kubi_train import contract, data, geometry, pipeline, train


#: The same table as ``CROP_TABLE`` in models/src/crop.rs: both sides must agree on every width.
CROP_TABLE = [
    (64, 32), (160, 32), (183, 32), (200, 35),
    (220, 39),  # 38.5: half rounds up (Python's round() would give 38)
    (256, 45), (320, 56), (448, 78), (640, 112), (672, 118), (960, 168),
    (1260, 221),  # 220.5: half rounds up
    (1280, 224), (1920, 336), (2560, 448), (8192, 1434),
]


class CropSide(unittest.TestCase):
    def test_the_crop_keeps_the_papers_share_of_the_width(self):
        for w, want in CROP_TABLE:
            self.assertEqual(contract.crop_for_width(w), want, w)
        self.assertEqual(contract.crop_for_width(0), contract.MIN_CROP)

    def test_image_sizes_the_crop_does_not_fit_are_refused(self):
        self.assertEqual(contract.check_image_size(448, 252), 78)
        self.assertEqual(contract.check_image_size(320, 240), 56)
        self.assertEqual(contract.check_image_size(1280, 224), 224)
        self.assertEqual(contract.check_image_size(64, 64), 32)
        for w, h in [(1280, 223), (63, 240), (320, 8193)]:
            with self.assertRaises(ValueError, msg=(w, h)):
                contract.check_image_size(w, h)
        with self.assertRaises(ValueError):
            data.SyntheticDataset(1, 2, width=1280, height=200)


class Geometry(unittest.TestCase):
    def test_interior_patches_match_the_paper_at_1280(self):
        for i in range(2, 14):
            x, _ = geometry.eq1_2(i, 8, 100.0, 50.0, 1280, 720, 224)
            self.assertEqual(x, 1280 * (i + 0.5) / 16 + (100.0 - 112))
        self.assertEqual(geometry.eq1_2(8, 8, 112.0, 0.0, 1280, 720, 224)[0], 680.0)

    def test_interior_patches_match_the_paper_at_448_with_an_even_crop(self):
        c = contract.crop_for_width(448)
        for i in range(1, 15):
            x, _ = geometry.eq1_2(i, 8, 30.0, 50.0, 448, 252, c)
            self.assertEqual(x, 448 * (i + 0.5) / 16 + (30.0 - c / 2))
        self.assertEqual(geometry.patch_crop_origin(1, 8, 448, 252, c)[0], 3)
        self.assertEqual(geometry.patch_crop_origin(0, 8, 448, 252, c)[0], 0)
        self.assertEqual(geometry.patch_crop_origin(15, 8, 448, 252, c)[0], 370)

    def test_half_integer_centres_round_half_up(self):
        self.assertEqual(geometry.patch_crop_origin(8, 8, 1280, 720, 224), (568, 271))
        self.assertEqual(geometry.eq1_2(8, 8, 0.0, 10.0, 1280, 720, 224)[1], 281.0)

    def test_borders_clamp(self):
        self.assertEqual(geometry.patch_crop_origin(0, 0, 1280, 720, 224), (0, 0))
        self.assertEqual(geometry.eq1_2(0, 0, 40.0, 22.0, 1280, 720, 224), (40.0, 22.0))
        self.assertEqual(geometry.patch_crop_origin(15, 15, 1280, 720, 224), (1056, 496))
        self.assertEqual(geometry.eq1_2(15, 15, 223.0, 223.0, 1280, 720, 224), (1279.0, 719.0))
        self.assertEqual(geometry.patch_crop_origin(8, 1, 1280, 720, 224)[1], 0)
        self.assertEqual(geometry.patch_crop_origin(8, 3, 1280, 720, 224)[1], 46)
        self.assertEqual(geometry.patch_crop_origin(15, 15, 448, 252, 78), (370, 174))
        self.assertEqual(geometry.eq1_2(15, 15, 77.0, 77.0, 448, 252, 78), (447.0, 251.0))
        for c, size, crop, want in [
            (0.0, 1280, 224, 0), (111.4, 1280, 224, 0), (112.0, 1280, 224, 0), (112.5, 1280, 224, 1),
            (640.0, 1280, 224, 528), (1280.0, 1280, 224, 1056), (-1e9, 720, 224, 0), (1e9, 720, 224, 496),
            (math.nan, 720, 224, 248), (5.0, 224, 224, 0),
            (100.0, 448, 78, 61), (100.0, 448, 79, 61), (100.2, 448, 79, 61), (447.0, 448, 78, 370),
            (math.nan, 252, 78, 87),
        ]:
            self.assertEqual(geometry.crop_origin_1d(c, size, crop), want, (c, size, crop))
        with self.assertRaises(ValueError):
            geometry.crop_origin_1d(0.0, 100, 224)

    def test_round_trip_of_a_label(self):
        for w, h in [(320, 240), (448, 252), (1280, 720)]:
            c = contract.crop_for_width(w)
            for x, y in [(0.0, 0.0), (w - 0.1, h - 0.1), (5.0, h - 40.1), (w / 2, 120.0)]:
                i, j = geometry.patch_of(x, y, w, h)
                x0, y0 = geometry.patch_crop_origin(i, j, w, h, c)
                self.assertTrue(0 <= x - x0 < c and 0 <= y - y0 < c, (w, h, x, y))
                gx, gy = geometry.eq1_2(i, j, x - x0, y - y0, w, h, c)
                self.assertAlmostEqual(gx, x, places=4)
                self.assertAlmostEqual(gy, y, places=4)

    def test_crop_copies_pixels(self):
        img = pipeline.test_image(300, 250, 0)
        for side in (224, 52, 32):
            c, origin = geometry.foveal_crop(img, 299.0, 249.0, side)
            self.assertEqual(c.shape, (side, side, 3))
            self.assertEqual(origin, (300 - side, 250 - side))
            self.assertTrue(np.array_equal(c[-1, -1], img[249, 299]))
            self.assertTrue(np.array_equal(c[0, 0], img[250 - side, 300 - side]))


class SmallCrops(unittest.TestCase):
    """The networks run on crops as small as the floor (32) and keep the fine answer in the crop."""

    def test_small_networks_at_the_floor_and_at_448_wide(self):
        import torch

        from kubi_train import nets

        for side in (contract.MIN_CROP, contract.crop_for_width(448)):
            torch.manual_seed(0)
            n = nets.build(nets.NetsConfig.small(), side)
            self.assertEqual(n.crop, side)
            crops = torch.randint(0, 256, (2, side, side, 3), dtype=torch.uint8)
            xy = n.fine(crops)
            self.assertEqual(tuple(xy.shape), (2, 2))
            # The output is centred on the crop: 0..side for a head output in -1..1.
            self.assertTrue(bool(((xy > -side) & (xy < 2 * side)).all()), xy)
            state = torch.zeros(2, contract.state_dim(True))
            self.assertEqual(tuple(n.act(crops, crops, state).shape), (2, 50, 10))
            # A crop of another side is refused (it would run, in the wrong units).
            with self.assertRaises(ValueError):
                n.act(crops[:, :-1, :-1], crops[:, :-1, :-1], state)
            with self.assertRaises(ValueError):
                n.fine(crops[:, 1:, 1:])
        with self.assertRaises(ValueError):
            nets.build(nets.NetsConfig.small(), contract.MIN_CROP - 1)

    def test_resnet18_runs_at_the_floor(self):
        import dataclasses

        import torch

        from kubi_train import nets

        side = contract.MIN_CROP
        f = nets.ResNet18()(torch.zeros(2, 3, side, side))
        self.assertEqual(tuple(f.shape), (2, 512, 1, 1))
        # ACT probes its feature map in eval mode: ResNet18's 1×1 at 32 must not trip BatchNorm.
        cfg = dataclasses.replace(nets.ActConfig.small(), backbone="resnet18")
        act = nets.ACT(contract.state_dim(False), side, cfg)
        self.assertTrue(act.backbone.training)
        self.assertEqual(tuple(act.cam_pos.shape), (1, 1, cfg.dim))
        crops = torch.zeros(2, side, side, 3, dtype=torch.uint8)
        out = act(crops, crops, torch.zeros(2, contract.state_dim(False)))
        self.assertEqual(tuple(out.shape), (2, 50, 10))

    def test_samples_cut_the_crop_of_the_image_width(self):
        s = data.Samples(data.SyntheticDataset(1, 3, width=448, height=252), with_neck=True)
        self.assertEqual(s.crop, 78)
        b = s.sample(1)
        for key in ("fine_left", "fine_right", "fov_left", "fov_right"):
            self.assertEqual(b[key].shape, (78, 78, 3), key)
        self.assertTrue(((b["fine_xy"] >= 0) & (b["fine_xy"] < 78)).all(), b["fine_xy"])

    def test_export_refuses_networks_built_for_another_crop(self):
        from kubi_train import export, nets

        n = nets.build(nets.NetsConfig.small(), 78)
        with tempfile.TemporaryDirectory() as d:
            with self.assertRaises(ValueError) as e:
                export.export_all(n, d, 320, 240, quiet=True)
        self.assertIn("56", str(e.exception))
        specs = export.graph_specs(448, 252, True)
        self.assertEqual(specs["act"]["inputs"][0]["shape"], [-1, 78, 78, 3])
        self.assertEqual(specs["gaze_fine"]["inputs"][0]["shape"], [-1, 78, 78, 3])
        self.assertEqual(specs["neck"]["inputs"][0]["shape"], [-1, 252, 448, 3])


class Targets(unittest.TestCase):
    def test_chunks_pad_and_deltas(self):
        ep = data.SyntheticDataset(1, 12).episode(0)
        arm, pad = data.arm_chunk(ep, 5)
        self.assertEqual(arm.shape, (50, 10))
        self.assertFalse(pad[:7].any())
        self.assertTrue(pad[7:].all())
        np.testing.assert_array_equal(arm[0], ep.arm_action[5])
        np.testing.assert_array_equal(arm[-1], ep.arm_action[-1])
        d, npad = data.neck_chunk(ep, 0)
        np.testing.assert_allclose(d[0], ep.neck_action[0] - ep.neck[0], atol=1e-7)
        np.testing.assert_allclose(d.sum(0), ep.neck_action[9] - ep.neck[0], atol=1e-6)
        self.assertFalse(npad.any())


class TrainSmoke(unittest.TestCase):
    def test_a_few_steps_train_export_and_run(self):
        with tempfile.TemporaryDirectory() as out:
            args = train.parser().parse_args(
                ["--out", out, "--steps", "2", "--batch", "2", "--episodes", "2", "--length", "8",
                 "--log-every", "1", "--threads", "2", "--device", "cpu"])
            m = train.train(args)
            self.assertEqual(len(m["log"]), 2)
            for name, r in m["export"].items():
                self.assertLess(r["max_abs_diff_vs_torch"], 1e-3, name)
            metrics = json.loads(open(f"{out}/metrics.json").read())
            self.assertIn("test", metrics)
            self.assertEqual(metrics["device"], "cpu")
            p = pipeline.OrtPipeline(f"{out}/onnx")
            left, right = pipeline.test_image(320, 240, 0), pipeline.test_image(320, 240, 1)
            r = p.infer(left, right, np.zeros(10, np.float32), np.zeros(2, np.float32))
            self.assertEqual(r["arm_chunk"].shape, (50, 10))
            self.assertEqual(r["neck_chunk"].shape, (10, 2))


class NeckKeypoints(unittest.TestCase):
    """The neck net's ``keypoints`` pooling (the cpu profile's): positions, and its ONNX export."""

    def test_spatial_softmax_finds_where_a_feature_is(self):
        import torch

        from kubi_train import nets

        f = torch.full((1, 2, 7, 9), -30.0)
        f[0, 0, 0, 8] = 30.0  # channel 0: top right
        f[0, 1, 6, 0] = 30.0  # channel 1: bottom left
        xy = nets.SpatialSoftmax()(f)[0]
        np.testing.assert_allclose(xy.numpy(), [1.0, -1.0, -1.0, 1.0], atol=1e-4)  # x0, x1, y0, y1

    def test_a_keypoint_neck_exports_and_matches_torch(self):
        import torch

        from kubi_train import export, nets

        torch.manual_seed(0)
        cfg = nets.NetsConfig.small()
        cfg.neck_pool = "keypoints"
        n = nets.build(cfg, contract.crop_for_width(160))
        self.assertIsNotNone(n.neck.keypoints)
        with tempfile.TemporaryDirectory() as out:
            m = export.export_all(n, out, 160, 120, info={})
            self.assertLess(m["info"]["export"]["neck"]["max_abs_diff_vs_torch"], 1e-3)
        with self.assertRaises(ValueError):
            nets.NeckNet("tiny_cnn", pool="max")


class NeckGaze(unittest.TestCase):
    """``NetsConfig.neck_gaze``: the neck net also takes the predicted gaze (contract 4)."""

    def test_a_gaze_neck_exports_with_a_third_input_and_uses_it(self):
        import torch

        from kubi_train import export, nets

        torch.manual_seed(0)
        cfg = nets.NetsConfig.small()
        cfg.neck_gaze = True
        n = nets.build(cfg, contract.crop_for_width(160))
        n.neck.gaze_std.set([80.0, 60.0, 80.0, 60.0], [40.0, 30.0, 40.0, 30.0])
        with tempfile.TemporaryDirectory() as out:
            m = export.export_all(n, out, 160, 120, info={})
            self.assertEqual(m["contract_version"], 4)
            names = [t["name"] for t in m["graphs"]["neck"]["inputs"]]
            self.assertEqual(names, ["left", "right", "gaze"])
            self.assertEqual(m["graphs"]["neck"]["inputs"][2]["shape"], [-1, 4])
            self.assertLess(m["info"]["export"]["neck"]["max_abs_diff_vs_torch"], 1e-3)
            # The onnxruntime pipeline feeds it the gaze it predicted.
            p = pipeline.OrtPipeline(out)
            left, right = pipeline.test_image(160, 120, 0), pipeline.test_image(160, 120, 1)
            r = p.infer(left, right, np.zeros(10, np.float32), np.zeros(2, np.float32))
            self.assertEqual(r["neck_chunk"].shape, (10, 2))
            # A given gaze replaces the prediction in ACT's state and the neck's input.
            given = np.array([20.0, 20.0, 25.0, 20.0], np.float32)
            g = p.infer(left, right, np.zeros(10, np.float32), np.zeros(2, np.float32), given)
            np.testing.assert_array_equal(g["state"][10:14], given)
            self.assertFalse(np.allclose(g["gaze"], r["gaze"]))
            self.assertFalse(np.allclose(g["neck_chunk"], r["neck_chunk"]))
        l, r_ = torch.zeros(1, 120, 160, 3, dtype=torch.uint8), torch.zeros(1, 120, 160, 3, dtype=torch.uint8)
        with torch.no_grad():
            a = n.neck(l, r_, torch.tensor([[20.0, 20.0, 25.0, 20.0]]))
            b = n.neck(l, r_, torch.tensor([[140.0, 100.0, 145.0, 100.0]]))
        self.assertFalse(torch.allclose(a, b))
        with self.assertRaises(ValueError):
            n.neck(l, r_)

    def test_the_gaze_neck_learns_from_the_states_gaze_noise_included(self):
        import torch

        from kubi_train import nets

        ds = data.SyntheticDataset(2, 12, 160, 120)
        samples = data.Samples(ds, True, [0, 1])
        torch.manual_seed(0)
        cfg = nets.NetsConfig.small()
        cfg.neck_gaze = True
        n = nets.build(cfg, samples.crop)
        stats = samples.statistics()
        n.act.state_std.set(*stats["state"])
        n.act.action_std.set(*stats["arm"])
        n.neck.out.set(*stats["neck"])
        n.neck.gaze_std.set(stats["state"][0][train.GAZE_COLS], stats["state"][1][train.GAZE_COLS])
        b = samples.batch([0, 4, 7, 13])

        def neck_loss(**kw):
            torch.manual_seed(1)
            return float(train.losses(n, b, **kw)["neck"])

        clean = neck_loss()
        g = lambda: torch.Generator().manual_seed(5)
        noisy = neck_loss(state_noise=(40.0, 0.0), generator=g())
        self.assertNotAlmostEqual(noisy, clean, places=5)
        self.assertEqual(noisy, neck_loss(state_noise=(40.0, 0.0), generator=g()))


class RobustTraining(unittest.TestCase):
    """``--neck-weighting`` and ``--state-noise-*`` (train.losses)."""

    def setUp(self):
        import torch

        from kubi_train import nets

        ds = data.SyntheticDataset(2, 12, 160, 120)
        self.samples = data.Samples(ds, True, [0, 1])
        torch.manual_seed(0)
        self.n = nets.build(nets.NetsConfig.small(), self.samples.crop)
        stats = self.samples.statistics()
        self.n.act.state_std.set(*stats["state"])
        self.n.act.action_std.set(*stats["arm"])
        self.n.neck.out.set(*stats["neck"])

    def losses(self, b, **kw):
        import torch

        torch.manual_seed(1)  # the CVAE's z is drawn: the same draw in every call
        return {k: float(v) for k, v in train.losses(self.n, b, **kw).items()}

    def test_consistent_neck_noise_moves_the_gaze_where_the_apple_would_show(self):
        import torch

        from kubi_train import contract

        st = torch.zeros(3, 16)
        st[:, 14] = torch.tensor([0.1, -0.4, 0.0])  # yaw
        st[:, 15] = torch.tensor([0.0, 0.6, 1.0])  # pitch, down
        fx, fy = contract.pixels_per_rad(448, 252)
        self.assertAlmostEqual(fx, 224 / math.tan(math.radians(54)), places=6)
        draw = lambda c: train.noisy_state(st, (0.0, 0.02), torch.Generator().manual_seed(3), c)
        plain, moved = draw(None), draw((fx, fy))
        d = plain[:, 14:16] - st[:, 14:16]
        self.assertTrue(torch.equal(plain[:, 14:16], moved[:, 14:16]), "the same neck draw")
        self.assertTrue(bool((d.abs() > 0).all()))
        self.assertTrue(torch.equal(plain[:, 10:14], st[:, 10:14]), "no gaze noise asked")
        want_x = fx * torch.cos(st[:, 15]) * d[:, 0]
        want_y = -fy * d[:, 1]
        for col, want in ((10, want_x), (11, want_y), (12, want_x), (13, want_y)):
            torch.testing.assert_close(moved[:, col], want)
        # The arm's columns are never touched.
        self.assertTrue(torch.equal(moved[:, :10], st[:, :10]))

    def test_weighting_with_no_floor_counts_only_frames_whose_head_moves(self):
        b = self.samples.batch([0, 3, 5])
        # Frame 0's head moves; the others' are made still (targets zero, not padded).
        b["neck"][1:] = 0.0
        b["neck_pad"][:] = False
        self.assertGreater(float(np.abs(b["neck"][0]).sum()), 0.0)
        alone = {k: v[:1] for k, v in b.items()}
        weighted = self.losses(b, neck_weighting=0.0)["neck"]
        self.assertAlmostEqual(weighted, self.losses(alone)["neck"], places=5)
        self.assertNotAlmostEqual(weighted, self.losses(b)["neck"], places=3)
        # A large floor weights every frame alike: the unweighted mean.
        self.assertAlmostEqual(self.losses(b, neck_weighting=1e6)["neck"], self.losses(b)["neck"], places=4)

    def test_state_noise_changes_only_acts_loss_and_is_reproducible(self):
        import torch

        b = self.samples.batch([0, 4, 7, 13])
        clean = self.losses(b)
        self.assertEqual(self.losses(b, state_noise=(0.0, 0.0)), clean)
        g = lambda: torch.Generator().manual_seed(5)
        noisy = self.losses(b, state_noise=(40.0, 0.3), generator=g())
        self.assertEqual(noisy, self.losses(b, state_noise=(40.0, 0.3), generator=g()))
        self.assertNotAlmostEqual(noisy["act"], clean["act"], places=4)
        for k in ("coarse", "fine", "neck"):
            self.assertEqual(noisy[k], clean[k], k)
        # The batch itself is left as it was (the noise goes on a copy).
        np.testing.assert_array_equal(b["state"], self.samples.batch([0, 4, 7, 13])["state"])


class Devices(unittest.TestCase):
    def test_auto_picks_what_torch_sees_and_a_missing_gpu_is_an_error(self):
        import torch

        want = "cuda" if torch.cuda.is_available() else "cpu"
        self.assertEqual(train.pick_device("auto").type, want)
        self.assertEqual(train.pick_device("cpu").type, "cpu")
        if not torch.cuda.is_available():
            with self.assertRaises(SystemExit):
                train.pick_device("cuda")


class Frames(unittest.TestCase):
    def test_spilled_frames_read_back_the_same_jpegs_and_pixels(self):
        import io

        from PIL import Image

        from kubi_train import recording

        jpegs = []
        for k in range(5):
            buf = io.BytesIO()
            Image.fromarray(pipeline.test_image(64, 48, k % 2)).save(buf, format="JPEG", quality=80)
            jpegs.append(buf.getvalue())
        mem = recording.JpegFrames(list(jpegs), 64, 48)
        spilled = recording.JpegFrames(list(jpegs), 64, 48)
        with tempfile.TemporaryDirectory() as d:
            spilled.spill(__import__("pathlib").Path(d) / "x.jpegs")
            self.assertTrue(spilled.spilled and not mem.spilled)
            self.assertEqual(len(spilled), 5)
            self.assertEqual(spilled.nbytes_compressed, sum(map(len, jpegs)))
            for t in range(5):
                self.assertEqual(spilled.jpeg(t), jpegs[t])
                np.testing.assert_array_equal(spilled[t], mem[t])
            self.assertEqual(mem[0].shape, (48, 64, 3))
            with self.assertRaises(IndexError):
                spilled.jpeg(5)
            del spilled


class RecordingMath(unittest.TestCase):
    """The pieces of kubi_train.recording that need no recording (the e2e loop in
    tests/e2e_loop.rs reads real ones)."""

    def test_ur5_at_zero_matches_the_dh_table(self):
        from kubi_train import recording

        t = recording.ur5_forward([0.0] * 6)
        # All joints at zero (UR's documented zero pose): x = a2 + a3, y = -(d4 + d6),
        # z = d1 - d5.
        np.testing.assert_allclose(t[:3, 3], [-0.81725, -0.19145, -0.005491], atol=1e-9)

    def test_pose10_round_trip_and_quaternions(self):
        from kubi_train import recording

        q = [0.3, -1.2, 1.1, -1.5, -1.57, 0.4]
        m = recording.ur5_forward(q)
        p = recording.matrix_pose10(m, 0.7)
        self.assertEqual(p[9], 0.7)
        np.testing.assert_allclose(recording.pose10_matrix(p), m, atol=1e-12)
        half = math.pi / 4  # 90° about z
        r = recording.quat_matrix([1, 2, 3], [0, 0, math.sin(half), math.cos(half)])
        np.testing.assert_allclose(r[:3, :3], [[0, -1, 0], [1, 0, 0], [0, 0, 1]], atol=1e-12)
        np.testing.assert_allclose(r[:3, 3], [1, 2, 3])

    def test_a_file_that_is_not_a_recording_is_refused_with_its_name(self):
        from kubi_train import recording

        with tempfile.TemporaryDirectory() as d:
            bad = f"{d}/junk.mcap"
            with open(bad, "wb") as f:
                f.write(b"not an mcap file")
            with self.assertRaises(recording.RecordingError) as e:
                recording.read_episode(bad)
            self.assertIn("junk.mcap", str(e.exception))
            with self.assertRaises(recording.RecordingError):
                recording.RecordingDataset([d], outcomes=("bogus",))
            with self.assertRaises(recording.RecordingError):
                recording.RecordingDataset([f"{d}/missing"])


class BackboneWeights(unittest.TestCase):
    """A weights file loads whole or not at all, and the error names the file and the keys."""

    def test_a_matching_file_loads_every_tensor(self):
        import torch
        import torchvision

        from kubi_train import nets

        src = torchvision.models.resnet18(weights=None)
        vit = nets.ViT(dim=32, depth=1, heads=2, mlp_ratio=2.0)
        with tempfile.TemporaryDirectory() as d:
            torch.save(src.state_dict(), f"{d}/resnet18.pth")
            torch.save(vit.state_dict(), f"{d}/vit.pth")
            net = nets.ResNet18(f"{d}/resnet18.pth")
            got = nets.vit_backbone("tiny_vit", f"{d}/vit.pth")
        torch.testing.assert_close(net.body[0].weight, src.conv1.weight)
        torch.testing.assert_close(net.body[7][1].conv2.weight, src.layer4[1].conv2.weight)
        for k, v in vit.state_dict().items():
            torch.testing.assert_close(got.state_dict()[k], v, msg=k)

    def test_a_wrong_file_fails_and_says_which_keys(self):
        import torch
        import torchvision

        from kubi_train import nets

        with tempfile.TemporaryDirectory() as d:
            tiny = f"{d}/tiny_cnn.pth"
            torch.save(nets.TinyCNN().state_dict(), tiny)
            with self.assertRaises(nets.WeightsError) as e:
                nets.ResNet18(tiny)
            msg = str(e.exception)
            self.assertIn("tiny_cnn.pth", msg)
            self.assertIn("missing keys: conv1.weight, bn1.weight", msg)
            self.assertIn("8 unexpected keys: body.0.weight, body.0.bias", msg)

            # Right names, one tensor left out: still refused, naming the one.
            partial = torchvision.models.resnet18(weights=None).state_dict()
            del partial["fc.weight"]
            torch.save(partial, f"{d}/partial.pth")
            with self.assertRaises(nets.WeightsError) as e:
                nets.ResNet18(f"{d}/partial.pth")
            self.assertIn("1 missing keys: fc.weight", str(e.exception))

            # A ResNet file as ViT weights, a ViT of another width, and not a state dict.
            resnet = f"{d}/resnet18.pth"
            torch.save(torchvision.models.resnet18(weights=None).state_dict(), resnet)
            with self.assertRaises(nets.WeightsError) as e:
                nets.vit_backbone("tiny_vit", resnet)
            self.assertIn("unexpected keys", str(e.exception))
            wide = f"{d}/wide_vit.pth"
            torch.save(nets.ViT(dim=64, depth=1, heads=2, mlp_ratio=2.0).state_dict(), wide)
            with self.assertRaises(nets.WeightsError) as e:
                nets.vit_backbone("tiny_vit", wide)
            self.assertIn("size mismatch", str(e.exception))
            torch.save([1, 2, 3], f"{d}/list.pth")
            with self.assertRaises(nets.WeightsError) as e:
                nets.ResNet18(f"{d}/list.pth")
            self.assertIn("not a state dict", str(e.exception))


if __name__ == "__main__":
    unittest.main()


class Resume(unittest.TestCase):
    def test_a_resumed_run_goes_on_from_its_checkpoint_and_ends_where_an_uninterrupted_one_does(self):
        base = ["--batch", "2", "--episodes", "2", "--length", "8", "--log-every", "1", "--threads", "2",
                "--device", "cpu", "--no-export", "--resume", "--checkpoint-every", "2",
                "--neck-weighting", "0.01", "--state-noise-gaze-px", "4", "--state-noise-neck-rad", "0.02",
                "--gaze-shift-prob", "0.5"]
        with tempfile.TemporaryDirectory() as a, tempfile.TemporaryDirectory() as b:
            whole = train.train(train.parser().parse_args(["--out", a, "--steps", "4"] + base))
            # The same run stopped after step 2 (its checkpoint then says step 2), then resumed.
            first = train.parser().parse_args(["--out", b, "--steps", "4"] + base)
            import torch
            real_save = torch.save
            calls = []

            def stop_after_first_checkpoint(obj, path, *k, **kw):
                real_save(obj, path, *k, **kw)
                if str(path).endswith(".tmp"):
                    calls.append(obj["step"])
                    if obj["step"] == 2:
                        raise KeyboardInterrupt

            torch.save = stop_after_first_checkpoint
            try:
                with self.assertRaises(KeyboardInterrupt):
                    train.train(first)
            finally:
                torch.save = real_save
            self.assertEqual(calls, [2])
            resumed = train.train(train.parser().parse_args(["--out", b, "--steps", "4"] + base))
            self.assertEqual([r["step"] for r in resumed["log"]], [1, 2, 3, 4])
            for ra, rb in zip(whole["log"], resumed["log"]):
                for k in ("coarse", "fine", "act", "neck"):
                    self.assertAlmostEqual(ra[k], rb[k], places=4, msg=f"step {ra['step']} {k}")
            # Another configuration refuses the checkpoint rather than mixing runs.
            with self.assertRaises(SystemExit):
                train.train(train.parser().parse_args(["--out", b, "--steps", "6"] + base))


class OutOfViewFilter(unittest.TestCase):
    def test_episodes_out_of_view_at_rest_are_listed_and_a_missing_index_is_an_error(self):
        from kubi_train import recording
        with tempfile.TemporaryDirectory() as d:
            lines = [{"index": 0, "file": "/elsewhere/episode-0000.mcap", "out_of_view_at_rest": False},
                     {"index": 1, "file": "/elsewhere/episode-0001.mcap", "out_of_view_at_rest": True}]
            with open(f"{d}/episodes.jsonl", "w") as f:
                f.write("\n".join(json.dumps(x) for x in lines) + "\n{\"index\": 2, \"fi")
            got = recording.out_of_view_at_rest([d])
            self.assertEqual(list(got), [f"{d}/episode-0001.mcap"])
            with open(f"{d}/episodes.jsonl", "a") as f:
                f.write("\n" + json.dumps({"index": 3, "file": "x.mcap", "out_of_view_at_rest": None}) + "\n")
            with self.assertRaises(recording.RecordingError):
                recording.out_of_view_at_rest([d])
        with tempfile.TemporaryDirectory() as empty:
            with self.assertRaises(recording.RecordingError):
                recording.out_of_view_at_rest([empty])


class Report(unittest.TestCase):
    def test_table_heatmap_and_classes_come_from_the_trial_files(self):
        import os
        from kubi_train import report
        with tempfile.TemporaryDirectory() as d:
            for row, wins in (("neck", {0, 1, 2}), ("no_neck", {2})):
                os.makedirs(f"{d}/eval/{row}/deterministic")
                with open(f"{d}/eval/{row}/deterministic/trials.jsonl", "w") as f:
                    for pos in range(4):
                        t = {"position": pos, "row": pos // 2, "column": pos % 2, "seed": 1001, "trial": 0,
                             "apple_start": [0.4 + 0.1 * (pos // 2), -0.1 * (pos % 2), 0.755],
                             "in_view": pos >= 2, "outcome": "success" if pos in wins else "failure",
                             # Grid 0 wholly out of view at rest, 1 partly, 2 and 3 in view.
                             "rest_visibility": [["outside"] * 2, ["partial", "outside"], ["inside"] * 2,
                                                 ["inside"] * 2][pos],
                             "class": "success" if pos in wins else "never_reached", "policy_hash": row * 4}
                        f.write(json.dumps(t) + "\n")
                    f.write("{\"torn")
            os.makedirs(f"{d}/train/neck")
            with open(f"{d}/train/neck/metrics.json", "w") as f:
                json.dump({"args": {"steps": 2}, "train_seconds": 1.0, "test": {"act_loss": 0.5},
                           "log": [{"step": 1, "act": 2.0}, {"step": 2, "act": 1.0}]}, f)
            # Two policy replies: one with the apple in the image, one with it below the image
            # (not a gaze the net could see: left out of Fig. 6 and counted apart).
            with open(f"{d}/eval/neck/deterministic/gaze.jsonl", "w") as f:
                for true_y, err in ((100.0, 1.5), (300.0, 120.0)):
                    f.write(json.dumps({"width": 448, "height": 252, "true_left": [200.0, true_y],
                                        "ecc_deg": 31.0, "err_px": err}) + "\n")
            os.makedirs(f"{d}/collect/neck")
            with open(f"{d}/collect/neck/episodes.jsonl", "w") as f:
                for i, outcome in enumerate(("success", "success", "failure")):
                    f.write(json.dumps({"index": i, "seed": 1, "outcome": outcome, "frames": 10, "seconds": 2.0,
                                        "wall_seconds": 4.0, "out_of_view_at_rest": i == 0, "lockstep": True,
                                        "software": "kubi test"}) + "\n")
                f.write(json.dumps({"index": 2, "seed": 1, "outcome": "success", "frames": 12, "seconds": 2.5,
                                    "wall_seconds": 5.0, "out_of_view_at_rest": False, "lockstep": True,
                                    "software": "kubi test"}) + "\n")
            out = report.write(__import__("pathlib").Path(d))
            rep = json.loads(open(f"{d}/report.json").read())
            gaze = rep["gaze"]["neck/deterministic"]
            self.assertEqual(gaze["outside_image"], 1)
            self.assertEqual(sum(gaze["n"]), 1)
            self.assertIn(1.5, gaze["median_err_px"])
            col = rep["collection"]["neck"]
            self.assertEqual((col["episodes"], col["expert_successes"], col["frames"]), (3, 3, 32))
            self.assertEqual((col["episode_wall_s"], col["wholly_out_of_view_at_rest"]), (13.0, 1))
            self.assertEqual(rep["table"]["neck/deterministic"]["total"], [3, 4])
            self.assertEqual(rep["table"]["neck/deterministic"]["out_of_view"], [2, 2])
            self.assertEqual(rep["table"]["no_neck/deterministic"]["in_view"], [1, 2])
            self.assertEqual(rep["table"]["no_neck/deterministic"]["classes"]["never_reached"], 3)
            self.assertEqual(rep["heatmaps"]["neck/deterministic"]["1,1"], [0, 1])
            self.assertEqual(rep["table"]["neck/deterministic"]["wholly_out"], [1, 1])
            self.assertEqual(rep["table"]["neck/deterministic"]["partly_out"], [1, 1])
            self.assertEqual(rep["table"]["no_neck/deterministic"]["wholly_out"], [0, 1])
            # Targets: with neck 3/4 total misses 95 %, 2/2 out of view meets 90 %; without neck
            # 1/2 in view misses 85 %, 0/2 out of view meets "at most 25 %".
            met = {(g["row"], g["measure"]): g["met"] for g in rep["targets"]}
            self.assertEqual(met, {("neck", "total"): False, ("neck", "out_of_view"): True,
                                   ("no_neck", "in_view"): False, ("no_neck", "out_of_view"): True})
            text = out.read_text()
            self.assertIn("| with neck | deterministic | 3/4 (75.0 %) | 1/2 (50.0 %) | 2/2 (100.0 %) | "
                          "1/1 (100.0 %) | 1/1 (100.0 %) | 164/176", text)
            self.assertEqual({g["trials"] for g in rep["targets"]}, {4})
            self.assertFalse(any(g["whole"] for g in rep["targets"]))
            self.assertIn("| without neck | deterministic | out of view ≤ 25 % | 0/2 (0.0 %) | "
                          "met, on 4 of the protocol's 176 trials |", text)
            self.assertIn("| neck | 3 | 3 | 32 |", text)
            # No deployed row, so no real-time table.
            self.assertNotIn("real_time", rep)
            self.assertNotIn("The deployed mode in real time", text)
            for png in ("fig5_heatmaps.png", "training_curves.png", "fig6_gaze_error.png"):
                self.assertGreater(os.path.getsize(f"{d}/{png}"), 1000, png)


    def test_a_deployed_row_reports_its_real_time_figures(self):
        import os
        from kubi_train import report
        with tempfile.TemporaryDirectory() as d:
            os.makedirs(f"{d}/eval/neck/deployed")
            with open(f"{d}/eval/neck/deployed/trials.jsonl", "w") as f:
                for pos, (replies, frames) in enumerate(((600, 750), (150, 500), (300, 600))):
                    f.write(json.dumps({
                        "position": pos, "row": 0, "column": pos, "seed": 1001, "trial": 0, "in_view": True,
                        "rest_visibility": ["inside"] * 2, "class": "success", "policy_hash": "h",
                        "apple_start": [0.5, -0.1 * pos, 0.755],
                        "counters": {"policy_replies": replies, "policy_steps": 750, "frames_published": frames,
                                     "overruns": pos, "policy_stalls": 0, "policy_gaps": 1, "policy_errors": 0},
                    }) + "\n")
            text = report.write(__import__("pathlib").Path(d)).read_text()
            rt = json.loads(open(f"{d}/report.json").read())["real_time"]["neck/deployed"]
            self.assertEqual(rt["trials"], 3)
            self.assertAlmostEqual(rt["replies_per_step_median"], 0.4)
            self.assertAlmostEqual(rt["replies_per_step_min"], 0.2)
            self.assertEqual((rt["frames_per_trial_median"], rt["frames_per_trial_min"]), (600, 500))
            self.assertEqual((rt["overruns"], rt["gaps"]), (3, 3))
            self.assertIn("| with neck | 3 | 0.40 (0.20) | 600 (500) | 3 | 0 | 3 | 0 |", text)


class WarmStart(unittest.TestCase):
    def test_init_loads_an_earlier_runs_weights_and_refuses_other_networks(self):
        import torch
        base = ["--batch", "2", "--episodes", "2", "--length", "8", "--threads", "2", "--device", "cpu",
                "--no-export", "--steps", "1"]
        with tempfile.TemporaryDirectory() as a, tempfile.TemporaryDirectory() as b:
            train.train(train.parser().parse_args(["--out", a] + base))
            first = torch.load(f"{a}/checkpoint.pt", weights_only=False)
            # Zero steps of training from it: the weights come back unchanged.
            train.train(train.parser().parse_args(["--out", b, "--init", f"{a}/checkpoint.pt", "--lr", "0"] + base))
            again = torch.load(f"{b}/checkpoint.pt", weights_only=False)
            for net, sd in first["state_dicts"].items():
                for k, v in sd.items():
                    if v.dtype.is_floating_point:
                        torch.testing.assert_close(again["state_dicts"][net][k], v, msg=f"{net}.{k}")
            with self.assertRaises(SystemExit):
                train.train(train.parser().parse_args(["--out", b, "--init", f"{a}/checkpoint.pt", "--size", "cpu"] + base))

    def test_train_nets_changes_only_the_named_networks(self):
        import torch
        base = ["--batch", "2", "--episodes", "2", "--length", "8", "--threads", "2", "--device", "cpu",
                "--no-export"]
        with tempfile.TemporaryDirectory() as a, tempfile.TemporaryDirectory() as b, \
                tempfile.TemporaryDirectory() as c:
            train.train(train.parser().parse_args(["--out", a, "--steps", "1"] + base))
            first = torch.load(f"{a}/checkpoint.pt", weights_only=False)
            m = train.train(train.parser().parse_args(
                ["--out", b, "--init", f"{a}/checkpoint.pt", "--train-nets", "act", "--steps", "3",
                 "--lr", "1e-2", "--state-noise-gaze-px", "1"] + base))
            self.assertEqual({k for row in m["log"] for k in row} - {"step", "elapsed_s"}, {"act"})
            again = torch.load(f"{b}/checkpoint.pt", weights_only=False)
            for net, sd in first["state_dicts"].items():
                same = all(torch.equal(again["state_dicts"][net][k], v) for k, v in sd.items())
                self.assertEqual(same, net != "act", net)
            # A new ACT beside the earlier gaze and neck: ACT's weights are a fresh start's.
            train.train(train.parser().parse_args(
                ["--out", c, "--init", f"{a}/checkpoint.pt", "--init-nets", "coarse,fine,neck",
                 "--train-nets", "act", "--steps", "1", "--lr", "0"] + base))
            fresh = torch.load(f"{c}/checkpoint.pt", weights_only=False)["state_dicts"]
            self.assertTrue(all(torch.equal(fresh["neck"][k], v) for k, v in first["state_dicts"]["neck"].items()))
            self.assertFalse(all(torch.equal(fresh["act"][k], v) for k, v in first["state_dicts"]["act"].items()))
            for bad in (["--train-nets", "act,bogus", "--init", f"{a}/checkpoint.pt"],  # unknown name
                        ["--train-nets", "act"],  # nothing to take the other networks from
                        ["--train-nets", "neck", "--no-neck", "--init", f"{a}/checkpoint.pt"],
                        # fine and neck would be neither trained nor loaded
                        ["--train-nets", "act", "--init-nets", "coarse", "--init", f"{a}/checkpoint.pt"],
                        ["--init-nets", "act"]):  # nothing to take it from
                with self.assertRaises(SystemExit, msg=bad):
                    train.train(train.parser().parse_args(["--out", b, "--steps", "1"] + bad + base))


class GazeShift(unittest.TestCase):
    """finetune_gaze's translation augmentation moves image and label together and keeps both
    eyes' labels inside the image; the region table covers every picked frame."""

    def test_a_shift_moves_every_pixel_and_repeats_the_edge(self):
        from kubi_train import finetune_gaze as fg

        img = np.arange(6 * 8 * 3, dtype=np.uint8).reshape(6, 8, 3)
        s = data.shift_image(img, 2, -1)
        self.assertEqual(s.shape, img.shape)
        for y in range(6):
            for x in range(8):
                sx, sy = x - 2, y + 1  # the source pixel
                sx, sy = min(max(sx, 0), 7), min(max(sy, 0), 5)
                np.testing.assert_array_equal(s[y, x], img[sy, sx], err_msg=f"({x}, {y})")
        np.testing.assert_array_equal(data.shift_image(img, 0, 0), img)
        with self.assertRaises(ValueError):
            data.shift_image(img, 8, 0)

    def test_drawn_shifts_keep_both_labels_inside_and_reach_the_bottom_band(self):
        from kubi_train import finetune_gaze as fg

        rng = np.random.default_rng(0)
        w, h = 448, 252
        gaze = np.array([200.0, 120.0, 190.0, 121.0], np.float32)
        ys = []
        for _ in range(500):
            dx, dy = data.draw_shift(gaze, w, h, rng)
            g = gaze + [dx, dy, dx, dy]
            self.assertTrue(all(0 <= g[i] <= w - 1 for i in (0, 2)), g)
            self.assertTrue(all(0 <= g[i] <= h - 1 for i in (1, 3)), g)
            ys.append(g[1])
        self.assertGreater(max(ys), 0.875 * h)  # uniform over the image: the edge rows too
        self.assertLess(min(ys), 0.125 * h)
        for _ in range(100):
            dx, dy = data.draw_shift(gaze, w, h, rng, rows=(0.875, 1.0))
            self.assertGreaterEqual(gaze[1] + dy, 0.875 * h)
            self.assertLessEqual(gaze[3] + dy, h - 1)
        # A label beyond the frame: not shifted.
        for outside in ([200.0, 400.0, 190.0, 401.0], [-30.0, 100.0, -40.0, 100.0]):
            self.assertEqual(data.draw_shift(np.array(outside, np.float32), w, h, rng), (0, 0))

    def test_the_shifted_apple_is_under_its_shifted_label(self):
        from kubi_train import finetune_gaze as fg

        ds = data.SyntheticDataset(episodes=2, length=6, width=320, height=240, seed=3)
        s = data.Samples(ds, True)
        rng = np.random.default_rng(1)
        b = fg.gaze_batch(s, list(range(len(s))), 1.0, rng)
        moved = 0
        for k in range(len(s)):
            kk, t = s.index[k]
            g0 = ds.episode(kk).gaze[t]
            for eye, (gx, gy) in (("left", b["fine_xy"][k, 0]), ("right", b["fine_xy"][k, 1])):
                # The fine target is in crop pixels; the disc's colour must be under it.
                crop = b[f"fine_{eye}"][k]
                self.assertEqual(tuple(crop[int(gy), int(gx)]), (200, 30, 30), (k, eye))
            i = int(b["patch"][k, 0]) % contract.GRID
            moved += i != geometry.patch_of(g0[0], g0[1], 320, 240)[0]
        self.assertGreater(moved, 0)  # the labels did move

    def test_training_with_the_shift_changes_the_gaze_losses_only(self):
        base = ["--steps", "1", "--batch", "4", "--episodes", "2", "--length", "8", "--log-every", "1",
                "--threads", "2", "--device", "cpu", "--no-export"]
        with tempfile.TemporaryDirectory() as a, tempfile.TemporaryDirectory() as b:
            plain = train.train(train.parser().parse_args(["--out", a] + base))["log"][0]
            shifted = train.train(train.parser().parse_args(["--out", b, "--gaze-shift-prob", "1"] + base))["log"][0]
        # Step 1's losses are before any update: ACT and the neck saw the same frames.
        self.assertEqual(plain["act"], shifted["act"])
        self.assertEqual(plain["neck"], shifted["neck"])
        self.assertNotEqual(plain["coarse"], shifted["coarse"])
        self.assertNotEqual(plain["fine"], shifted["fine"])

    def test_a_run_loads_back_with_its_weights(self):
        import torch
        from kubi_train import nets

        with tempfile.TemporaryDirectory() as out:
            train.train(train.parser().parse_args(
                ["--out", out, "--steps", "1", "--batch", "2", "--episodes", "2", "--length", "6",
                 "--threads", "2", "--device", "cpu", "--no-export"]))
            ck, metrics, n = nets.load_run(out)
            self.assertEqual(metrics["train_frames"] > 0, True)
            for k, m in n.modules().items():
                for name, t in m.state_dict().items():
                    self.assertTrue(torch.equal(t, ck["state_dicts"][k][name]), f"{k}.{name}")

    def test_the_region_table_counts_every_picked_eye_image(self):
        import torch
        from kubi_train import finetune_gaze as fg, nets

        torch.manual_seed(0)
        ds = data.SyntheticDataset(episodes=1, length=12, width=320, height=240, seed=4)
        s = data.Samples(ds, True)
        n = nets.build(nets.NetsConfig.small(True), s.crop)
        t = fg.gaze_by_region(n, s, stride=2, seed=0, batch=4)
        for name in ("as_recorded", "shifted_bottom"):
            self.assertEqual(sum(b["eye_images"] for b in t[name].values()), 2 * 6, name)
        self.assertEqual(t["shifted_bottom"]["bottom 1/8"]["eye_images"], 2 * 6)
