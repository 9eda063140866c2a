"""`structvpr reconstruct TRAVERSAL --backend B`: point cloud and poses of one traversal, written
to `<traversal>/recon/<backend>/` (recon.cloud), with a quality report against the simulator's
ground truth when the traversal has one. A finished run is not repeated (unless `overwrite`);
stereo-dso checkpoints as it goes and resumes where it stopped. The folder keeps a log of the runs
that wrote it (log.txt)."""

import collections
import dataclasses
import json
import logging
import time
from pathlib import Path

import numpy as np

from core.config import COUNT_MAX, choice, ranged, validate
from core.errors import ConfigError, DataError
from core.files import atomic_path, read_npz, remove_temporaries
from core.log import log_to
from simworld.traversal import Traversal

from .cloud import Reconstruction, load_report
from .colmap import ColmapConfig, run_colmap
from .colmap_import import import_colmap
from .dso_external import run_dso_external
from .quality import point_accuracy, summary_lines, trajectory_errors
from .stereo_dso import StereoDSO
from .stereo_dso_config import StereoDSOConfig

logger = logging.getLogger(__name__)

BACKENDS = ("stereo-dso", "colmap-known", "colmap-sfm", "dso-external", "colmap-import")
MIN_FRAMES = 2


@dataclasses.dataclass
class ReconstructConfig:
    traversal: str = ""
    models: str = ""  # real RobotCar: the SDK's models/ folder
    backend: str = choice("stereo-dso", *BACKENDS)
    frames: int = ranged(0, 0, COUNT_MAX)  # use only the first N frames (0: all)
    overwrite: bool = False  # redo a finished reconstruction
    checkpoint_every: int = ranged(25, 1, COUNT_MAX)  # stereo-dso: frames between checkpoints
    dso_binary: str = ""  # dso-external: executable (else $DSO_BINARY)
    model: str = ""  # colmap-import: folder of the COLMAP model to import
    quiet: bool = False
    stereo_dso: StereoDSOConfig = dataclasses.field(default_factory=StereoDSOConfig)
    colmap: ColmapConfig = dataclasses.field(default_factory=ColmapConfig)


def output_dir(traversal_dir, backend):
    return Path(traversal_dir) / "recon" / backend


def _settings(config):
    """What must match for a finished or checkpointed run to be reused."""
    keep = {"frames": config.frames}
    if config.backend == "stereo-dso":
        keep["stereo_dso"] = dataclasses.asdict(config.stereo_dso)
    elif config.backend == "colmap-import":
        keep["model"] = str(Path(config.model).resolve())
    elif config.backend.startswith("colmap"):
        keep["colmap"] = dataclasses.asdict(config.colmap)
    return keep


def main(config):
    """Reconstructs one traversal; returns the report (also in report.json). The folder it
    writes keeps a log of the runs (log.txt)."""
    t, n = _open(config)
    folder = output_dir(t.path, config.backend)
    with log_to(folder):
        return _reconstruct(t, n, config, folder)


def _say(config):
    """How a run reports its progress: at INFO, or DEBUG when the config asks for quiet."""
    return logger.debug if config.quiet else logger.info


def _open(config):
    """(traversal, frames to reconstruct) of a config, checked."""
    validate(config, "reconstruct")  # a config built in code, as loading checks one
    if not config.traversal:
        raise ConfigError("no traversal given")
    if config.backend == "colmap-import" and not config.model:
        raise ConfigError(
            "backend colmap-import needs a COLMAP model: --model PATH (a folder with "
            "cameras, images and points3D as .bin or .txt)"
        )
    if config.model and config.backend != "colmap-import":
        raise ConfigError(
            f"a model (--model) is imported only by backend colmap-import, not {config.backend}"
        )
    t = Traversal.open(config.traversal, models=config.models or None)
    n = len(t) if config.frames <= 0 else min(config.frames, len(t))
    if n < MIN_FRAMES:
        raise DataError(
            t.path / "stereo.timestamps",
            f"{n} frame(s); a reconstruction needs at least {MIN_FRAMES}",
        )
    return t, n


def _reconstruct(t, n, config, folder):
    say = _say(config)
    settings = _settings(config)
    if (folder / "report.json").exists() and not config.overwrite:
        report = load_report(folder)
        if report.get("settings") == json.loads(json.dumps(settings)):
            say(f"{folder}: already reconstructed (overwrite=True to redo)")
            if not (folder / "trajectory.png").exists():  # finished before the picture existed
                _trajectory_png(t, Reconstruction.load(folder), report, folder)
            return report
        say(f"{folder}: settings changed; reconstructing again")
    folder.mkdir(parents=True, exist_ok=True)
    # report.json marks a finished run: gone until this one finishes
    (folder / "report.json").unlink(missing_ok=True)
    remove_temporaries(folder)  # files a killed run had not finished
    rec, events, seconds, alignment = _run_backend(t, n, config, folder, settings)
    report = make_report(t, rec, config.backend, events, seconds)
    report["settings"] = settings
    if alignment is not None:
        report["alignment"] = alignment
    _trajectory_png(t, rec, report, folder)  # before report.json, the completion mark
    rec.save(folder, report)
    (folder / "progress.npz").unlink(missing_ok=True)
    for line in summary_lines(report):
        say(line)
    say(f"wrote {folder}/points.npz, poses.npz, report.json, trajectory.png")
    return report


def _run_backend(t, n, config, folder, settings):
    """(Reconstruction, events, seconds, the colmap-import alignment or None) of the backend."""
    start = time.perf_counter()
    alignment = None
    if config.backend == "stereo-dso":
        return (*_run_stereo_dso(t, n, config, folder, settings), None)
    if config.backend == "dso-external":
        rec, events = run_dso_external(t, n, config.dso_binary, folder)
    elif config.backend == "colmap-import":
        rec, events, alignment = import_colmap(
            t, n, config.model, config.colmap.max_alignment_residual
        )
    else:
        rec, events = run_colmap(
            t, n, config.backend, config.colmap, folder, fresh=config.overwrite
        )
    return rec, events, time.perf_counter() - start, alignment


def _trajectory_png(t, rec, report, folder):
    from .figure import save_trajectory_png  # matplotlib only when a picture is drawn

    return save_trajectory_png(t, rec, report, folder / "trajectory.png")


def make_report(t, rec, backend, events, seconds):
    n = len(rec.timestamps)
    report = dict(
        backend=backend,
        traversal=str(t.path),
        frames=n,
        keyframes=int(len(rec.keyframes)),
        points=int(len(rec.xyz)),
        points_per_frame=len(rec.xyz) / n,
        points_per_keyframe=len(rec.xyz) / max(len(rec.keyframes), 1),
        tracked_frames=int(rec.valid.sum()),
        events=events,
        seconds=seconds,
        frames_per_second=n / max(seconds, 1e-9),
        has_sim=t.has_sim,
        reference_poses="traversal poses (ground truth in simulation)",
    )
    report["event_counts"] = dict(collections.Counter(e["event"] for e in events))
    report["trajectory"] = trajectory_errors(rec.poses, t.poses[:n], rec.valid)
    if t.has_sim:
        report["accuracy"] = point_accuracy(t, rec)
    return report


def _run_stereo_dso(t, n, config, folder, settings):
    """(Reconstruction, events, seconds) of stereo-dso, resumed from its checkpoint where one
    of these settings is there, and checkpointed every config.checkpoint_every frames."""
    say = _say(config)
    vo = StereoDSO(t, config.stereo_dso)
    progress = folder / "progress.npz"
    first, spent = 0, 0.0
    if progress.exists() and not config.overwrite:
        try:
            st = read_npz(progress, "checkpoint")
            if str(st["settings"]) == json.dumps(settings, sort_keys=True):
                first = vo.restore(st)
                spent = float(st["seconds"])
                say(f"{folder}: resuming at frame {first} of {n}")
        except (
            DataError,
            KeyError,
            IndexError,
            TypeError,
            ValueError,
        ) as e:  # damaged: not ours to trust
            say(f"{progress}: unreadable checkpoint ({e}); starting over")
            vo, first, spent = StereoDSO(t, config.stereo_dso), 0, 0.0
    start = time.perf_counter()
    for i in range(first, n):
        vo.process(i)
        done = i + 1
        if done % config.checkpoint_every == 0 and done < n:
            with atomic_path(progress) as tmp:
                np.savez(
                    tmp,
                    settings=np.array(json.dumps(settings, sort_keys=True)),
                    seconds=spent + time.perf_counter() - start,
                    **vo.state(done),
                )
            say(
                f"stereo-dso: frame {done}/{n}, {len(vo.kf_indices)} keyframes, "
                f"{done / (spent + time.perf_counter() - start):.1f} frames/s",
            )
    vo.finish()
    return vo.reconstruction(n), vo.events, spent + time.perf_counter() - start
