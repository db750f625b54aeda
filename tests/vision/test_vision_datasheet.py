"""Vision's datasheet lens comes from a head description, and may be off from the real lens.

The plant images through ESCHeR's lens; a vision whose datasheet (``--head-file``) says
the fovea magnifies 20 % more sees the same pixels but reads other angles from them:
its ``error_deg`` is the datasheet's angle of the centroid, and the self-motion it
predicts through the lens is larger. (Issue 14's robustness test: no datasheet is exact.)
"""

from __future__ import annotations

import argparse
import math
import threading

import pytest

from escher.bus import MemoryBus
from escher.node import Node
from escher.schemas import codec, keys
from escher.schemas.messages import Frame, TargetObservation
from escher.services.optics import HeadDescription, LensModel
from escher.services.vision import service
from escher.services.vision.scenes import Scene, light, rest_joints

HEAD = "vd"
OFF = LensModel(magnification=LensModel().magnification * 1.2)


def answers(frames: list[Frame], *argv: str) -> list[TargetObservation]:
    """What ``escher run vision --eye right --frames N ARGV`` answers to ``frames``."""
    net = MemoryBus()
    node = Node("vision-right", HEAD, net)
    parser = argparse.ArgumentParser()
    service.add_arguments(parser)
    args = parser.parse_args(["--eye", "right", "--frames", str(len(frames)), *argv])
    got: list[TargetObservation] = []
    net.attach().subscribe(f"escher/{HEAD}/vision/right/target",
                           lambda k, p: got.append(codec.decode(p, TargetObservation)))
    result: list[int] = []
    thread = threading.Thread(target=lambda: result.append(service.run(node, args)), daemon=True)
    ready = threading.Event()
    net.attach().watch_liveliness(f"escher/{HEAD}/alive/vision-right", lambda k, alive: alive and ready.set())
    thread.start()
    assert ready.wait(10.0)
    sender = net.attach()
    for f in frames:
        sender.put(f"escher/{HEAD}/{keys.camera('right')}", codec.encode(f))
    thread.join(20.0)
    node.close()
    assert result == [0] and len(got) == len(frames)
    return sorted(got, key=lambda o: o.frame)


@pytest.fixture(scope="module")
def turning(scene: Scene) -> list[Frame]:
    """A world-fixed light 1.5 deg right of the right eye's axis, the eye turning 1 deg a frame."""
    target = scene.point_at("right", rest_joints(), 1.5, 0.0, 2.0)
    return [scene.frame("right", rest_joints(vergence_right=-1.0 * k), [light(target)], t=k / 30, index=k)[0]
            for k in range(3)]


def test_a_datasheet_off_by_20_percent_reads_other_angles_from_the_same_pixels(tmp_path, turning):
    path = tmp_path / "datasheet.yaml"
    path.write_text(HeadDescription(name="off", lens=OFF).model_dump_json())  # JSON is YAML too
    real, off = answers(turning), answers(turning, "--head-file", str(path))
    for r, o in zip(real, off, strict=True):
        assert r.seen and o.seen
        assert o.centroid == r.centroid and o.error == r.error  # the same pixels, the same pixel error
        for obs, lens in ((r, LensModel()), (o, OFF)):
            h, _ = (math.degrees(a) for a in lens.angles_from_pixel(*obs.centroid))
            assert obs.error_deg[0] == pytest.approx(h, abs=0.01)  # each reads its own datasheet
        # In the fovea the angle is atan(r / f0): the datasheet's larger f0 reads a smaller one.
        assert math.tan(math.radians(o.error_deg[0])) / math.tan(math.radians(r.error_deg[0])) == \
            pytest.approx(LensModel().f0 / OFF.f0, rel=0.01)
    assert OFF.f0 / LensModel().f0 == pytest.approx(1.128, abs=1e-3)  # 20 % on m, 12.8 % on f0 (k shrinks)
    # The eye's own motion: right for the real lens (1 deg a frame at the foveal scale),
    # larger through the datasheet that magnifies the fovea more.
    true_ego = -LensModel().f0 * math.radians(1.0) * 30
    for k in (1, 2):
        assert real[k].ego_flow[0] == pytest.approx(true_ego, rel=0.03)
        assert off[k].ego_flow[0] / real[k].ego_flow[0] > 1.1


def test_the_default_datasheet_is_escher_s_lens(tmp_path):
    parser = argparse.ArgumentParser()
    service.add_arguments(parser)
    assert service.datasheet_from_args(parser.parse_args([])) == LensModel()
    path = tmp_path / "head.yaml"
    path.write_text("lens: {magnification: 9.24}\n")
    assert service.datasheet_from_args(parser.parse_args(["--head-file", str(path)])).magnification == 9.24
