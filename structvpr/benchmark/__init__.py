"""`structvpr benchmark RECIPE --out DIR`: the paper's whole protocol from one recipe.

A recipe (scenes/benchmarks/<name>.toml, a BenchmarkRecipe) names the world, the traversals
(conditions, drive seed, spacing, resolution), the geographic split, the reconstruction, the
grids, the training preset and the runs, the seeds and the evaluation. The benchmark runs

    generate -> reconstruct -> voxelize (every grid) -> train (every run x seed) -> evaluate
    (per seed) -> DIR/report/report.md (means and spreads over the seeds, the paper's findings)

through each stage's own `main` (structvpr.pipeline), so a killed benchmark resumes where it
stopped: run the same command again. Runs whose branches were trained alike by another run
(`branches_from`) only train their compound stage.

DIR/recipe.toml        the recipe as resolved (a rerun with another recipe is refused)
DIR/data/              the dataset (split.toml: the recipe's split)
DIR/runs/<run>-s<seed> the training runs
DIR/eval/seed-<seed>/  evaluate's report for the runs and baselines of one seed
DIR/report/            report.md, results.json, dimension.png
DIR/times.json         the seconds of each step; DIR/log.txt the log of every run

A recipe with several worlds (`[data] world_seeds`) runs all of it once per world, each in
DIR/world-<seed>/ (its world.toml, data/, runs/, eval/); the report pools them.

A recipe of kind "sim2real" (`kind = "sim2real"`, scenes/benchmarks/sim2real.toml) is the
sim-to-real study instead, `structvpr benchmark sim2real --real FOLDER --out DIR`: appearance
descriptors trained on generated traversals only (its variants x seeds), scored with their
random initialisation and the image baselines on the real image sets in FOLDER
(sim2real_run.main; its report: sim2real_report).

The modules: recipe (the recipe and what follows from it), jobs (training runs and evaluations
of a recipe), run (main), report (DIR/report/), scores (the metrics per method, world, seed
and pair), tables and findings (the report's sections); sim2real (the study's recipe),
sim2real_run and sim2real_report.
"""

from . import sim2real_run
from .recipe import BenchmarkRecipe, load_recipe, recipe_kind
from .run import main, rebuild_report
from .sim2real import Sim2RealRecipe

__all__ = [
    "BenchmarkRecipe",
    "Sim2RealRecipe",
    "load_recipe",
    "main",
    "rebuild_report",
    "recipe_kind",
    "sim2real_run",
]
