"""Tests of kubi_train: Eq. 1–2 and crops at the borders (the same cases as the Rust tests in
models/src/gaze.rs and crop.rs), chunk targets, and a few-step training run that exports and
verifies ONNX. Needs the train venv (`cargo xtask setup --train`); run from models/train:
``.venv/bin/python -m unittest discover -s tests -v``.
"""

import json
import math
import tempfile
import unittest

import numpy as np

from kubi_train import data, geometry, pipeline, train


class Geometry(unittest.TestCase):
    def test_interior_patches_match_the_paper_at_1280(self):
        for i in range(2, 14):
            x, _ = geometry.eq1_2(i, 8, 100.0, 50.0, 1280, 720)
            self.assertEqual(x, 1280 * (i + 0.5) / 16 + (100.0 - 112))
        self.assertEqual(geometry.eq1_2(8, 8, 112.0, 0.0, 1280, 720)[0], 680.0)

    def test_half_integer_centres_round_half_up(self):
        self.assertEqual(geometry.patch_crop_origin(8, 8, 1280, 720), (568, 271))
        self.assertEqual(geometry.eq1_2(8, 8, 0.0, 10.0, 1280, 720)[1], 281.0)

    def test_borders_clamp(self):
        self.assertEqual(geometry.patch_crop_origin(0, 0, 1280, 720), (0, 0))
        self.assertEqual(geometry.eq1_2(0, 0, 40.0, 22.0, 1280, 720), (40.0, 22.0))
        self.assertEqual(geometry.patch_crop_origin(15, 15, 1280, 720), (1056, 496))
        self.assertEqual(geometry.eq1_2(15, 15, 223.0, 223.0, 1280, 720), (1279.0, 719.0))
        self.assertEqual(geometry.patch_crop_origin(8, 1, 1280, 720)[1], 0)
        self.assertEqual(geometry.patch_crop_origin(8, 3, 1280, 720)[1], 46)
        for c, size, want in [(0.0, 1280, 0), (112.0, 1280, 0), (112.5, 1280, 1), (640.0, 1280, 528),
                              (1e9, 720, 496), (math.nan, 720, 248), (5.0, 224, 0)]:
            self.assertEqual(geometry.crop_origin_1d(c, size), want, (c, size))
        with self.assertRaises(ValueError):
            geometry.crop_origin_1d(0.0, 100)

    def test_round_trip_of_a_label(self):
        for x, y in [(0.0, 0.0), (319.9, 239.9), (5.0, 200.0), (160.0, 120.0)]:
            i, j = geometry.patch_of(x, y, 320, 240)
            x0, y0 = geometry.patch_crop_origin(i, j, 320, 240)
            self.assertTrue(0 <= x - x0 < 224 and 0 <= y - y0 < 224)
            gx, gy = geometry.eq1_2(i, j, x - x0, y - y0, 320, 240)
            self.assertAlmostEqual(gx, x, places=4)
            self.assertAlmostEqual(gy, y, places=4)

    def test_crop_copies_pixels(self):
        img = pipeline.test_image(300, 250, 0)
        c, origin = geometry.foveal_crop(img, 299.0, 249.0)
        self.assertEqual(origin, (76, 26))
        self.assertTrue(np.array_equal(c[-1, -1], img[249, 299]))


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
