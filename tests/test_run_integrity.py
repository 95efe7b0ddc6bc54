"""A run's own files, intact, one run at a time: damaged or foreign replay files and resume states
are refused before training starts, a second train.py on a running run's directory is refused,
signals and a full disk stop a run cleanly, and every refusal is one line."""

import errno
import os
import pickle
import shutil
import signal
import subprocess
import time
import uuid
from pathlib import Path

import pytest
import torch
from conftest import run_script
from test_checkpoint import WritesAFile
from test_reliability import RUN, assert_same_weights, command, final_weights, logs

from safelane.checkpoint import CheckpointManager, CheckpointWriteError

SAME_FILES = "the run's files are unchanged"


def environment():
    return dict(os.environ, SDL_VIDEODRIVER="dummy", OMP_NUM_THREADS="1")


def start(run_dir: Path, *args) -> subprocess.Popen:
    return subprocess.Popen(
        command(*RUN, *args, f"hydra.run.dir={run_dir}"),
        stdout=subprocess.PIPE,
        stderr=subprocess.PIPE,
        text=True,
        env=environment(),
    )


def finish(process: subprocess.Popen, timeout=300) -> subprocess.CompletedProcess:
    stdout, stderr = process.communicate(timeout=timeout)
    return subprocess.CompletedProcess(process.args, process.returncode, stdout, stderr)


def train(run_dir: Path, *args) -> subprocess.CompletedProcess:
    return run_script("train.py", *RUN, *args, f"hydra.run.dir={run_dir}", env=environment())


def one_line_error(out, code: int) -> str:
    """The refusal's message: exactly one line on stderr, ``error: ...``, and no traceback."""
    assert out.returncode == code, (out.returncode, out.stderr[-3000:])
    lines = out.stderr.strip().splitlines()
    assert len(lines) == 1 and lines[0].startswith("error: "), out.stderr[-3000:]
    assert "Traceback" not in out.stdout + out.stderr
    return lines[0]


def snapshot(run_dir: Path) -> dict[str, bytes]:
    """Every file of a run but Hydra's own and the lock (rewritten by each start)."""
    skip = {".hydra", "train.log", ".lock"}
    return {
        str(p.relative_to(run_dir)): p.read_bytes()
        for p in sorted(run_dir.rglob("*"))
        if p.is_file() and not skip & set(p.relative_to(run_dir).parts)
    }


def no_tmp(run_dir: Path) -> None:
    left = [str(p) for p in run_dir.rglob("*.tmp")]
    assert not left, f"left behind: {left}"


@pytest.fixture(scope="module")
def uninterrupted(tmp_path_factory):
    run_dir = tmp_path_factory.mktemp("uninterrupted") / "run"
    out = train(run_dir)
    assert out.returncode == 0, out.stderr
    return run_dir


# -- damaged or foreign replay files and resume states ----------------------------------------------
def _resume_state(run: Path) -> Path:
    return run / "checkpoints" / "resume_200.pt"


def _edit_resume(run: Path, change) -> None:
    state = torch.load(_resume_state(run), weights_only=False)
    change(state)
    torch.save(state, _resume_state(run))


def _truncate(path: Path) -> None:
    path.write_bytes(path.read_bytes()[: path.stat().st_size // 2])


def _nan_priority(path: Path) -> None:
    data = bytearray(path.read_bytes())
    data[8:16] = bytes.fromhex("000000000000f87f")  # float64 NaN, second leaf of the tree
    path.write_bytes(bytes(data))


def _other_dtype(path: Path) -> None:
    path.write_text(path.read_text().replace("float32", "float16"))


def _link_to_copy(run: Path, path: Path) -> None:
    """Replace ``path`` by a link to an identical copy outside the run (same bytes, same hash)."""
    outside = run.parent / "outside" / uuid.uuid4().hex / path.name
    outside.parent.mkdir(parents=True)
    shutil.move(path, outside)
    path.symlink_to(outside, target_is_directory=outside.is_dir())


def _payload(run: Path, path: Path) -> None:
    """A pickle that TorchRL's ``loads`` would unpickle (``prefetch.pkl``): it writes a marker."""
    path.write_bytes(pickle.dumps(WritesAFile(run / "payload_ran")))


def _wrong_optimizer_shapes(state) -> None:
    for values in state["optimizer"]["state"].values():
        for name, value in values.items():
            if isinstance(value, torch.Tensor) and value.ndim:
                values[name] = torch.zeros(3, 7)


REPLAY = "checkpoints/replay_200"
#: name -> (damage applied to a copy of the finished run, what the one line says)
DAMAGES = {
    "truncated_memmap": (
        lambda run: _truncate(run / REPLAY / "storage/observation.memmap"),
        "observation.memmap has 50000 bytes, its checkpoint recorded 100000",
    ),
    "meta_dtype": (
        lambda run: _other_dtype(run / REPLAY / "storage/meta.json"),
        "meta.json differs from what its checkpoint recorded",
    ),
    "nan_priority": (
        lambda run: _nan_priority(run / REPLAY / "sampler/sumtree.memmap"),
        "sumtree.memmap differs from what its checkpoint recorded",
    ),
    "missing_file": (
        lambda run: (run / REPLAY / "writer/metadata.json").unlink(),
        "metadata.json is missing",
    ),
    "extra_pickle": (
        lambda run: _payload(run, run / REPLAY / "extra.pkl"),
        "extra.pkl was not written by its checkpoint",
    ),
    "prefetch_payload": (
        lambda run: _payload(run, run / REPLAY / "prefetch.pkl"),
        "prefetch.pkl",
    ),
    "replay_folder_link": (
        lambda run: _link_to_copy(run, run / REPLAY),
        "replay_200 is a link, not the run's own folder",
    ),
    "replay_file_link": (
        lambda run: _link_to_copy(run, run / REPLAY / "storage/observation.memmap"),
        "observation.memmap is a link",
    ),
    "empty_resume_state": (
        lambda run: torch.save({}, _resume_state(run)),
        "the entry 'optimizer' is missing",
    ),
    "counters_wrong_type": (
        lambda run: _edit_resume(run, lambda s: s.__setitem__("counters", "many")),
        "the entry 'counters' is malformed",
    ),
    "garbage_simulators": (
        lambda run: _edit_resume(run, lambda s: s.__setitem__("simulators", b"\x80\x04garbage")),
        "its simulators cannot be unpickled",
    ),
    "no_replay_record": (
        lambda run: _edit_resume(run, lambda s: s.pop("replay_files")),
        "records no replay files (written before SafeLane checked them)",
    ),
    "optimizer_other_shapes": (
        lambda run: _edit_resume(run, _wrong_optimizer_shapes),
        "its optimizer state does not fit this run",
    ),
}
HINT = (
    "checkpoint_180 is intact: delete checkpoint_200.pt, resume_200.pt and replay_200/ in "
    "{}/checkpoints to resume from it"
)


def damaged_copy(uninterrupted: Path, tmp_path: Path, name: str) -> tuple[Path, dict]:
    run = tmp_path / name / "run"
    shutil.copytree(uninterrupted, run, symlinks=True)
    DAMAGES[name][0](run)
    return run, snapshot(run)


def assert_refused(run: Path, before: dict, message: str, name: str) -> None:
    assert DAMAGES[name][1] in message, (name, message)
    assert HINT.format(run) in message, (name, message)
    assert "\n" not in message
    assert not (run / "payload_ran").exists(), f"{name}: the payload ran"
    assert snapshot(run) == before, f"{name}: {SAME_FILES}"
    no_tmp(run)


@pytest.mark.parametrize("name", [n for n in DAMAGES if n != "optimizer_other_shapes"])
def test_damaged_or_foreign_checkpoint_files_are_refused(uninterrupted, tmp_path, name):
    """What train.py checks before Hydra writes anything (``check_train_jobs``): each damage to
    the latest checkpoint (of a finished run: the checks run all the same) is refused naming the
    file and the intact older checkpoint; nothing of the run changes and no payload runs."""
    from safelane.checkpoint import CheckpointError
    from safelane.resume import checkpoint_to_resume

    run, before = damaged_copy(uninterrupted, tmp_path, name)
    config = torch.load(run / "checkpoints/checkpoint_180.pt", weights_only=True)["config"]
    with pytest.raises(CheckpointError) as error:
        checkpoint_to_resume(run, config, resume=True)
    assert_refused(run, before, str(error.value), name)


def test_a_linked_checkpoints_folder_is_refused(uninterrupted, tmp_path):
    """Someone else's checkpoints, linked in whole: not the run's own, none of them is read."""
    from safelane.checkpoint import CheckpointError
    from safelane.resume import checkpoint_to_resume

    run = tmp_path / "run"
    shutil.copytree(uninterrupted, run)
    _link_to_copy(run, run / "checkpoints")
    config = torch.load(run / "checkpoints/checkpoint_200.pt", weights_only=True)["config"]
    with pytest.raises(CheckpointError, match="checkpoints is a link, not the run's own folder$"):
        checkpoint_to_resume(run, config, resume=True)


def test_train_py_refuses_damaged_checkpoints_in_one_line(uninterrupted, tmp_path):
    """The same through train.py, before training starts: a damaged replay file and a pickle
    payload (refused before Hydra starts), optimizer state of other shapes (refused when it is
    applied, before the first batch). Two runs at once."""
    names = ["truncated_memmap", "prefetch_payload", "optimizer_other_shapes"]
    runs = {name: damaged_copy(uninterrupted, tmp_path, name) for name in names}
    done = {}
    for batch in (names[:2], names[2:]):
        started = {name: start(runs[name][0]) for name in batch}
        done.update({name: finish(process) for name, process in started.items()})
    for name, out in done.items():
        assert_refused(*runs[name], one_line_error(out, 2), name)


def test_following_the_hint_resumes_from_the_intact_checkpoint_exactly(uninterrupted, tmp_path):
    run = tmp_path / "run"
    shutil.copytree(uninterrupted, run)
    for path in (run / REPLAY / "storage/observation.memmap", run / REPLAY / "prefetch.pkl"):
        _truncate(path)
    message = one_line_error(train(run), 2)
    assert HINT.format(run) in message
    checkpoints = run / "checkpoints"
    for entry in ("checkpoint_200.pt", "resume_200.pt"):
        (checkpoints / entry).unlink()
    shutil.rmtree(checkpoints / "replay_200")
    out = train(run)
    assert out.returncode == 0, out.stderr
    assert "resuming" in out.stdout and "checkpoint_180.pt" in out.stdout
    assert logs(run) == logs(uninterrupted)
    assert_same_weights(final_weights(run), final_weights(uninterrupted))


# -- one run per directory, signals -----------------------------------------------------------------
def _wait_for_frame(run_dir: Path, process: subprocess.Popen, frame: int) -> None:
    """Until the run has logged a batch at ``frame`` or later (its epsilon row)."""
    rows = run_dir / "logs" / "scalars" / "train" / "epsilon.csv"
    deadline = time.time() + 240
    while True:
        assert process.poll() is None, finish(process).stderr[-2000:]
        assert time.time() < deadline
        steps = [int(r.split(",")[0]) for r in rows.read_text().split()] if rows.exists() else []
        if steps and steps[-1] >= frame:
            return
        time.sleep(0.02)


def test_one_run_per_directory_and_clean_stops_resume_exactly(uninterrupted, tmp_path):
    """A second train.py on a running run's directory is refused before Hydra writes into it;
    SIGTERM and SIGINT stop the run after its batch with a checkpoint there (not at a checkpoint
    interval: exact all the same), SIGKILL leaves a lock that blocks nothing, and the resumed run
    ends as the uninterrupted one."""
    run = tmp_path / "run"
    sparse = "checkpoint.interval_frames=1000"  # no checkpoint but the stops' and the last
    first = start(run, sparse)
    _wait_for_frame(run, first, 60)
    first.send_signal(signal.SIGSTOP)  # holds its lock, writes nothing while the second starts
    try:
        before, hydra = snapshot(run), (run / ".hydra" / "config.yaml").read_text()
        message = one_line_error(train(run, sparse), 2)
        assert f"is in use by another training run (pid {first.pid})" in message
        assert snapshot(run) == before and (run / ".hydra/config.yaml").read_text() == hydra
    finally:
        first.send_signal(signal.SIGCONT)
    first.send_signal(signal.SIGTERM)
    message = one_line_error(finish(first), 143)
    assert message.startswith("error: interrupted by SIGTERM at frame ") and "rerun" in message
    stopped_at = int(message.split("at frame ")[1].split()[0])
    assert 60 <= stopped_at < 200, message
    assert CheckpointManager(run / "checkpoints").frames()[-1] == stopped_at
    no_tmp(run)

    second = start(run, sparse)  # resumes; stopped again, with Ctrl-C
    _wait_for_frame(run, second, stopped_at + 20)
    second.send_signal(signal.SIGINT)
    message = one_line_error(finish(second), 130)
    assert message.startswith("error: interrupted by SIGINT at frame ")
    no_tmp(run)

    third = start(run, sparse)  # killed: its lock dies with it
    _wait_for_frame(run, third, int(message.split("at frame ")[1].split()[0]) + 20)
    third.kill()
    third.communicate()

    out = train(run, sparse)
    assert out.returncode == 0, out.stderr
    assert logs(run) == logs(uninterrupted)
    assert_same_weights(final_weights(run), final_weights(uninterrupted))


# -- a full disk ------------------------------------------------------------------------------------
class FullDiskBuffer:
    """A replay buffer whose ``dumps`` fails as a full disk does, after writing part of it."""

    def __init__(self, buffer):
        self.buffer = buffer
        self.storage, self.sampler = buffer.storage, buffer.sampler

    def dumps(self, path):
        Path(path).mkdir()
        (Path(path) / "part.memmap").write_bytes(b"\0" * 100)
        raise OSError(errno.ENOSPC, os.strerror(errno.ENOSPC))


def test_a_failed_checkpoint_write_leaves_nothing_and_the_last_intact(
    uninterrupted, tmp_path, monkeypatch
):
    from safelane.replay import make_replay_buffer
    from safelane.resume import load_resume_point

    checkpoints = tmp_path / "checkpoints"
    shutil.copytree(uninterrupted / "checkpoints", checkpoints)
    before = snapshot(tmp_path)
    manager = CheckpointManager(checkpoints, keep=2)
    agent = torch.load(checkpoints / "checkpoint_200.pt", weights_only=True)
    resume = torch.load(checkpoints / "resume_200.pt", weights_only=False)
    buffer = make_replay_buffer(agent["config"]["replay"], 4)
    buffer.loads(checkpoints / "replay_200")
    with pytest.raises(CheckpointWriteError) as error:
        manager.save(agent, resume, 220, FullDiskBuffer(buffer))
    message = str(error.value)
    assert "\n" not in message
    assert message.startswith(f"cannot write {checkpoints / 'replay_220.tmp'}: No space left")
    assert message.endswith(f"the last checkpoint, {checkpoints / 'checkpoint_200.pt'}, is intact")
    assert snapshot(tmp_path) == before, "nothing is left of the failed checkpoint"
    load_resume_point(manager, 200)  # intact

    def no_space(_fd):
        raise OSError(errno.ENOSPC, os.strerror(errno.ENOSPC))

    with monkeypatch.context() as patch:  # the sync of the resume state's temporary file fails
        patch.setattr(os, "fsync", no_space)
        with pytest.raises(CheckpointWriteError, match="resume_220.pt: No space left on device"):
            manager.save(agent, resume, 220, buffer)
    assert snapshot(tmp_path) == before, "nothing is left of the failed checkpoint"
    with pytest.raises(CheckpointWriteError, match="resume_220.pt: Can't pickle"):
        manager.save(agent, {"not_picklable": lambda: None}, 220, buffer)
    assert snapshot(tmp_path) == before
    load_resume_point(manager, 200)


@pytest.fixture
def small_disk(tmp_path):
    """A 4 MiB tmpfs (root only): room for the run's first checkpoints, not for its later ones."""
    mount = tmp_path / "disk"
    mount.mkdir()
    mounted = shutil.which("mount") and subprocess.run(
        ["mount", "-t", "tmpfs", "-o", "size=4M", "tmpfs", str(mount)], capture_output=True
    )
    if not mounted or mounted.returncode != 0:
        pytest.skip("cannot mount a tmpfs here (needs root)")
    yield mount
    subprocess.run(["umount", "-l", str(mount)])


def test_a_full_disk_stops_the_run_in_one_line_and_it_resumes(uninterrupted, small_disk):
    run = small_disk / "run"
    message = one_line_error(train(run), 4)
    assert "No space left on device" in message and "rerun the same command" in message
    no_tmp(run)
    frames = CheckpointManager(run / "checkpoints").frames()
    assert frames and frames[-1] < 200, frames
    names = {p.name for p in (run / "checkpoints").iterdir()}
    assert names == {f"{k}_{f}{e}" for f in frames for k, e in CHECKPOINT_ENTRIES}, names
    subprocess.run(["mount", "-o", "remount,size=64M", str(small_disk)], check=True)
    out = train(run)
    assert out.returncode == 0, out.stderr
    assert logs(run) == logs(uninterrupted)
    assert_same_weights(final_weights(run), final_weights(uninterrupted))


CHECKPOINT_ENTRIES = (("checkpoint", ".pt"), ("resume", ".pt"), ("replay", ""))


# -- names ------------------------------------------------------------------------------------------
@pytest.mark.parametrize("name", ["../escaped", "x" * 101], ids=["parent", "too_long"])
def test_experiment_name_must_be_a_plain_name(tmp_path, name):
    out = run_script(  # the default run dir: outputs/<experiment_name>/... under the cwd
        "train.py",
        "experiment=smoke",
        f"experiment_name={name}",
        env=environment(),
        timeout=120,
        cwd=tmp_path,
    )
    assert "experiment_name" in one_line_error(out, 2)
    assert list(tmp_path.iterdir()) == [], "nothing is created"


@pytest.mark.parametrize("name", ["..", ".", "a/b", "with space", "é", "", "x" * 101, 3])
def test_path_names_are_checked(name):
    from safelane.validation import ConfigError, validate_path_names

    with pytest.raises(ConfigError, match="experiment_name"):
        validate_path_names({"experiment_name": name})
    validate_path_names({"experiment_name": "full-v2.1_seed" + "x" * 86})  # 100 characters
