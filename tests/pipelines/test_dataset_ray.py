"""The Ray backend on a real local 3-node cluster (head + 2 worker nodes, 1 CPU each, small object stores).

One cluster for the module (``ray.cluster_utils.Cluster``, started and shut down by this fixture's own
handle). Orchestration tests use ``fake_tracker``; one small real-tracker run through the CLI checks that
Ray's shards are byte-identical to loky's.
"""

from __future__ import annotations

import os
import signal
import subprocess
import sys
import threading
import time
from collections.abc import Iterator
from pathlib import Path
from typing import Any

import pytest

ray = pytest.importorskip("ray")
from ray.cluster_utils import Cluster  # noqa: E402

from hdtf3d.shards.validate import validate_dir  # noqa: E402
from pipelines.dataset import RunOptions, choose_split, plan_dataset, run_dataset  # noqa: E402

HERE = Path(__file__).resolve().parent
REPO = HERE.parents[1]
if str(HERE) not in sys.path:
    sys.path.insert(0, str(HERE))
os.environ["PYTHONPATH"] = os.pathsep.join([str(HERE), str(REPO), os.environ.get("PYTHONPATH", "")])
from tests.pipelines.fake_runs import folder_files, make_videos, read_ledger  # noqa: E402

_STORE = 80 * 1024 * 1024


@pytest.fixture(scope="module")
def cluster() -> Iterator[Cluster]:
    c = Cluster(initialize_head=True, head_node_args={"num_cpus": 1, "object_store_memory": _STORE,
                                                       "include_dashboard": False})  # fmt: skip
    try:
        for _ in range(2):
            c.add_node(num_cpus=1, object_store_memory=_STORE)
        c.wait_for_nodes()
        yield c
    finally:
        if ray.is_initialized():
            ray.shutdown()
        c.shutdown()


def _reference(videos: Path, out: Path) -> Path:
    """The same run in this process (inline backend): what every backend must produce byte for byte."""
    plan = plan_dataset([videos])
    opts = RunOptions(backend="inline", progress=False, track_module="fake_tracker")
    run_dataset(plan, choose_split(plan, 2, None, 7), out, {"tag": 1}, None, opts)
    return out


def _run_fake(videos: Path, out: Path, address: str, workers: int = 3, retries: int = 2,
              on_clip: Any = None) -> dict:  # fmt: skip
    plan = plan_dataset([videos])
    opts = RunOptions(workers=workers, backend="ray", ray_address=address, max_retries=retries,
                      progress=False, track_module="fake_tracker")  # fmt: skip
    return run_dataset(plan, choose_split(plan, 2, None, 7), out, {"tag": 1}, None, opts, on_clip)


def test_crashes_retried_then_recorded_with_signal_and_stage(cluster: Cluster, tmp_path: Path) -> None:
    marker = tmp_path / "crashed-once"
    videos = make_videos(tmp_path / "v", {
        "flaky.mp4": f"crash-once {marker} ok 6",  # kills its process once, then works
        "segv.mp4": "segv",  # kills its process every time
        "bad.mp4": "media",  # application error: never retried
        "fine.mp4": "ok 4",
    })  # fmt: skip
    out = tmp_path / "out"
    attempts: dict[str, int] = {}
    res = _run_fake(videos, out, cluster.address, retries=1,
                    on_clip=lambda c, o: attempts.__setitem__(c, o["attempts"]))  # fmt: skip
    assert res["clips"] == {"total": 4, "ok": 2, "failed": 2, "skipped": 0}
    assert attempts == {"flaky": 2, "segv": 2, "bad": 1, "fine": 1}
    ledger = read_ledger(out)
    assert sorted(ledger) == ["bad", "segv"]
    assert (ledger["segv"]["signal"], ledger["segv"]["stage"], ledger["segv"]["attempts"]) == (
        "SIGSEGV", "decode", 2)  # fmt: skip
    assert (ledger["bad"]["signal"], ledger["bad"]["stage"], ledger["bad"]["attempts"]) == (
        None, "decode", 1)  # fmt: skip
    assert validate_dir(out).ok
    assert res["split"]["train_clips"] + res["split"]["test_clips"] == 2  # failed clips not counted


def _parent(pid: int) -> int:
    try:
        return int(Path(f"/proc/{pid}/stat").read_text().rsplit(")", 1)[1].split()[1])
    except (OSError, IndexError, ValueError):
        return 0


def _node_running(cluster: Cluster, pid: int) -> Any:
    """The worker node whose raylet is an ancestor of process ``pid`` (None: none of them)."""
    raylets = {n.all_processes["raylet"][0].process.pid: n for n in cluster.worker_nodes}
    while pid > 1:
        if pid in raylets:
            return raylets[pid]
        pid = _parent(pid)
    return None


def test_worker_node_killed_mid_run_every_clip_finishes(cluster: Cluster, tmp_path: Path) -> None:
    started = tmp_path / "started"
    started.mkdir()
    spec = {f"s{i}_000.mp4": f"started {started} sleep 2 ok {5 + i}" for i in range(5)}
    videos, out = make_videos(tmp_path / "v", spec), tmp_path / "out"
    killed: list[str] = []

    def kill_a_busy_node() -> None:  # the worker node running a clip that has not finished yet
        deadline = time.monotonic() + 90
        while not killed and time.monotonic() < deadline:
            for marker in sorted(started.iterdir()):
                node = _node_running(cluster, int(marker.read_text()))
                if node is not None and not (out / "frames" / f"{marker.name}.parquet").exists():
                    cluster.remove_node(node, allow_graceful=False)  # raylet + workers die at once
                    killed.append(marker.name)
                    break
            time.sleep(0.05)

    killer = threading.Thread(target=kill_a_busy_node)
    attempts: dict[str, int] = {}
    killer.start()
    try:
        res = _run_fake(videos, out, cluster.address,
                        on_clip=lambda c, o: attempts.__setitem__(c, o["attempts"]))  # fmt: skip
    finally:
        killer.join()
        cluster.add_node(num_cpus=1, object_store_memory=_STORE)
        cluster.wait_for_nodes()
    assert len(killed) == 1, "no clip was seen running on a worker node"
    assert res["clips"] == {"total": 5, "ok": 5, "failed": 0, "skipped": 0}
    assert attempts[killed[0]] >= 2  # the clip on the lost node ran again elsewhere
    assert not read_ledger(out)
    report = validate_dir(out)
    assert report.ok, report.to_json()
    assert folder_files(out) == folder_files(_reference(videos, tmp_path / "ref"))


_SCRIPT = """
import sys
from pathlib import Path
from pipelines.dataset import RunOptions, choose_split, plan_dataset, run_dataset
plan = plan_dataset([sys.argv[1]])
run_dataset(plan, choose_split(plan, 2, None, 7), Path(sys.argv[2]), {"tag": 1}, None,
            RunOptions(workers=3, backend="ray", ray_address=sys.argv[3], progress=False,
                       track_module="fake_tracker"))
"""


def test_kill9_then_rerun_equals_uninterrupted_on_ray(cluster: Cluster, tmp_path: Path) -> None:
    spec = {f"s{i}_000.mp4": f"sleep 0.3 ok {10 + i}" for i in range(6)}
    spec["bad.mp4"] = "media"
    videos, killed = make_videos(tmp_path / "v", spec), tmp_path / "killed"
    ref = _reference(videos, tmp_path / "ref")
    proc = subprocess.Popen([sys.executable, "-c", _SCRIPT, str(videos), str(killed), cluster.address],
                            env=os.environ, start_new_session=True)  # fmt: skip
    deadline = time.monotonic() + 60
    while not list(killed.glob("frames/*.parquet")) and time.monotonic() < deadline:
        time.sleep(0.02)
    os.killpg(proc.pid, signal.SIGKILL)  # the driver, mid-run (Ray then ends its job's workers)
    proc.wait()
    assert list(killed.glob("frames/*.parquet"))
    time.sleep(2.0)  # let Ray finish tearing down the dead driver's tasks
    _run_fake(videos, killed, cluster.address)
    assert folder_files(killed) == folder_files(ref)
    assert validate_dir(killed).ok


def test_real_tracker_ray_cli_matches_loky(cluster: Cluster, tmp_path: Path, demo_clip: Path) -> None:
    from click.testing import CliRunner

    from hdtf3d.cli import main
    from tests.video_files import decoded_frames, encode_rgb_frames

    videos = tmp_path / "videos"
    videos.mkdir()
    encode_rgb_frames(videos / "spk_a_000.mp4", decoded_frames(demo_clip, 0, 6))
    encode_rgb_frames(videos / "spk_b_000.mp4", decoded_frames(demo_clip, 60, 5))
    (videos / "broken.mp4").write_bytes(b"\x00" * 64)
    outs = {}
    for backend in ("loky", "ray"):
        outs[backend] = tmp_path / backend
        extra = ["--ray-address", cluster.address] if backend == "ray" else []
        # 2 workers on both: 1 thread per clip on both (loky: 2 cores // 2; Ray: 1 CPU per node)
        args = ["dataset", str(videos), "-o", str(outs[backend]), "--workers", "2", "--backend", backend]
        res = CliRunner().invoke(main, [*args, *extra, "--json"])
        assert res.exit_code == 1, res.output  # the broken clip fails, on both
    assert folder_files(outs["ray"]) == folder_files(outs["loky"])
    assert sorted(read_ledger(outs["ray"])) == ["broken"]
    assert validate_dir(outs["ray"]).ok
