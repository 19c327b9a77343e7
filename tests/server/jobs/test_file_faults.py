"""A damaged file on disk (issue 23's fault suite): a real run's episode frames file corrupted after the
run finished. The frames route answers 409 naming the file and what to do (never 200 with bytes the
page and the viewer cannot read, never a 500); the run, its metric rows and its other episodes are
untouched and still served."""

from __future__ import annotations

import io
import zipfile
from collections.abc import Callable
from pathlib import Path

import numpy as np
import pytest

from server.settings import Settings
from tests.support.runs import metric_rows
from tests.support.server import TINY, ThreadServer

pytestmark = pytest.mark.timeout(600)


def _flip_middle(path: Path) -> None:
    """Damage the compressed data inside the zip (its directory still reads): a CRC or zlib error."""
    data = bytearray(path.read_bytes())
    with zipfile.ZipFile(path) as z:
        info = z.getinfo("frames.npy")
    start = info.header_offset + 30 + len(info.filename) + len(info.extra)  # the local header's size
    for i in range(start + info.compress_size // 3, start + info.compress_size // 3 + 64):
        data[i] ^= 0xFF
    path.write_bytes(bytes(data))


def _no_frames_array(path: Path) -> None:
    buf = io.BytesIO()
    np.savez_compressed(buf, other=np.zeros(3))
    path.write_bytes(buf.getvalue())


DAMAGE: dict[str, Callable[[Path], None]] = {
    "truncated": lambda p: p.write_bytes(p.read_bytes()[: p.stat().st_size // 2]),
    "flipped bytes": _flip_middle,
    "not an npz": lambda p: p.write_bytes(b"\x00garbage, as a disk error leaves it" * 40),
    "no frames array": _no_frames_array,
    "wrong dtype": lambda p: np.savez_compressed(p, frames=np.zeros((3, 8, 8, 3), np.float32)),
}


def test_a_corrupt_episode_frames_file_answers_409_and_changes_nothing_else(
    make_settings: Callable[..., Settings],
) -> None:
    settings = make_settings()
    with ThreadServer(settings) as lv:
        run = lv.client.post("/api/runs", json={**TINY, "name": "damaged frames"}).json()
        done = lv.wait_status(run["id"], {"succeeded", "failed"}, 300)
        assert done["status"] == "succeeded", done["error"]
        eps = lv.client.get(f"/api/runs/{run['id']}/episodes").json()
        framed = [e for e in eps if e["frames_path"]]
        assert len(framed) >= 2, eps  # budget.record_frames = 2 by default
        bad, good = framed[0], framed[1]
        url = f"/api/runs/{run['id']}/episodes/{bad['id']}/frames"
        intact = lv.client.get(url)
        assert intact.status_code == 200
        frames = np.load(io.BytesIO(intact.content))["frames"]
        assert frames.dtype == np.uint8 and frames.ndim == 4
        rows_before = sorted(metric_rows(settings.db_path, run["id"]))  # type: ignore[arg-type]
        assert rows_before
        path = Path(bad["frames_path"])
        original = path.read_bytes()
        name = str(path.resolve().relative_to(Path(settings.artifacts_dir).resolve()))

        for what, damage in DAMAGE.items():
            path.write_bytes(original)
            damage(path)
            r = lv.client.get(url)
            assert r.status_code == 409, (what, r.status_code, r.text[:300])
            detail = r.json()["detail"]
            assert f"frames file {name} is damaged" in detail, (what, detail)
            assert "Traceback" not in detail and "restore the file" in detail, (what, detail)
            # the rest of the run is untouched: its state, its rows, this episode's trajectory, the others
            assert lv.client.get(f"/api/runs/{run['id']}").json()["status"] == "succeeded"
            assert sorted(metric_rows(settings.db_path, run["id"])) == rows_before  # type: ignore[arg-type]
            one = lv.client.get(f"/api/runs/{run['id']}/episodes/{bad['id']}")
            assert one.status_code == 200 and one.json()["trajectory"]["actions"], what
            other = lv.client.get(f"/api/runs/{run['id']}/episodes/{good['id']}/frames")
            assert other.status_code == 200, (what, other.text[:300])
            assert np.load(io.BytesIO(other.content))["frames"].ndim == 4
            assert lv.client.get(f"/api/runs/{run['id']}/episodes").json() == eps

        path.write_bytes(original)  # restored from a copy: served again
        again = lv.client.get(url)
        assert again.status_code == 200 and again.content == intact.content
        path.unlink()  # removed: the route says there are none (the viewer renders from the trajectory)
        assert lv.client.get(url).status_code == 404
