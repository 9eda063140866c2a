"""`structvpr voxelize TRAVERSAL --grid bo|so|ptc`: one voxel grid per frame from a finished
reconstruction (or the simulator's ground truth, source "gt"), stored sparse in
`<traversal>/grids/<spec>.npz` (recon.grids), with a PNG of a few submaps beside it."""
import dataclasses
import sys

from simworld.traversal import Traversal
from structvpr.errors import ConfigError, DataError

from .cloud import Reconstruction
from .grids import GridSpec, build_grids, grid_path, load_grids, save_grids
from .gt import gt_reconstruction
from .reconstruct import output_dir
from .voxelize import DEFAULT_BOX, DEFAULT_SHAPE


@dataclasses.dataclass
class VoxelizeConfig:
    traversal: str = ""
    models: str = ""                # real RobotCar: the SDK's models/ folder
    kind: str = "bo"
    box: tuple[float, float, float] = DEFAULT_BOX
    shape: tuple[int, int, int] = DEFAULT_SHAPE
    keyframes: int = 10             # N: the submap holds the points of the last N keyframes
    source: str = "stereo-dso"      # a backend's reconstruction, or "gt"
    overwrite: bool = False
    preview: bool = True            # write <spec>.png beside the grids
    gt_stride: int = 8              # source gt: pixel lattice step (not in the spec name:
    gt_keyframe_distance: float = 1.0  # overwrite=True after changing these two)
    quiet: bool = False

    def spec(self):
        try:
            return GridSpec(self.kind, self.box, self.shape, self.keyframes, self.source)
        except ValueError as e:
            raise ConfigError(f"voxelize: {e}") from None


def main(config):
    """Writes the grids of one traversal; returns the path of the grid file."""
    if not config.traversal:
        raise ConfigError("no traversal given")
    spec = config.spec()
    t = Traversal.open(config.traversal, models=config.models or None)
    path = grid_path(t.path, spec)
    log = (lambda m: None) if config.quiet else (lambda m: print(m, file=sys.stderr, flush=True))
    if config.source == "gt":
        if not t.has_sim:
            raise DataError(t.path, "no sim/ folder: source 'gt' needs a simulated traversal")
        source_file = t.path / "sim" / "meta.json"
    else:
        source_file = output_dir(t.path, config.source) / "report.json"
        if not source_file.exists():
            raise DataError(output_dir(t.path, config.source),
                            f"no finished {config.source} reconstruction; run "
                            f"`structvpr reconstruct {t.path} --backend {config.source}` first")
    if path.exists() and not config.overwrite and path.stat().st_mtime >= source_file.stat().st_mtime:
        log(f"{path}: up to date (overwrite=True to redo)")
        return path
    rec = load_source(t, config.source, stride=config.gt_stride, keyframe_distance=config.gt_keyframe_distance)
    offsets, index, value, empty = build_grids(rec, spec)
    save_grids(path, spec, rec.timestamps, offsets, index, value, empty)
    n = len(empty)
    if empty.any():
        first = [int(i) for i in empty.nonzero()[0][:5]]
        log(f"voxelize: {int(empty.sum())} of {n} frames have an empty submap (flagged in "
            f"`empty`), e.g. frames {first}")
    log(f"wrote {path}: {n} grids, {len(index) / max(n, 1):.0f} non-zero voxels per grid")
    if config.preview:
        from .figure import save_submaps_png  # matplotlib only when a picture is wanted
        png = save_submaps_png(t, load_grids(t.path, spec), path.with_suffix(".png"))
        log(f"wrote {png}")
    return path


def load_source(t, source, **gt_options):
    """The finished Reconstruction of backend `source` of traversal `t`, or for "gt" the
    simulator's ground-truth structure (recon.gt.gt_reconstruction with `gt_options`)."""
    if source == "gt":
        return gt_reconstruction(t, **gt_options)
    rec = Reconstruction.load(output_dir(t.path, source))
    if len(rec.timestamps) > len(t) or (rec.timestamps != t.timestamps[:len(rec.timestamps)]).any():
        raise DataError(output_dir(t.path, source) / "poses.npz",
                        "frame timestamps differ from the traversal's; reconstruct it again")
    return rec
