"""One training stage's loop (learning.train runs the stages): every iteration mines when the
miner is due, takes one optimizer step on a balanced batch (each rank its share, in the stage's
precision), stops on a NaN loss, logs, validates and writes checkpoints on their schedules.

The loop's state (iteration, best score, history, timings, the losses since the last log line)
is one dict that <stage>/last.pt keeps, with the weights, the optimizer, both RNG states and the
miner, so that a resumed stage continues as if it had not stopped.
"""

import logging
import math
import time
from pathlib import Path

import numpy as np
import torch

from core.errors import DataError, StructVPRError

from . import checkpoint, curves, precision
from .augment import augment, sample_seeds
from .config import model_kwargs, stage_precision
from .distributed import ONE_PROCESS
from .inference import describe_samples, padded, to_device
from .losses import item_losses
from .mining import HardMiner, compose_batch
from .networks import build_model
from .pairs import PairIndex
from .reuse import load_pretrained
from .validation import Validator

logger = logging.getLogger(__name__)

STAGES = ("appearance", "structure", "composite")  # a stage's position here seeds its RNG


class TrainingDiverged(StructVPRError):
    """The loss became NaN or infinite; the last good checkpoint is kept."""


def train_stage(
    stage, config, train, val, run_dir, device, resume=False, init=None, ranks=ONE_PROCESS
):
    """Trains one stage to its iteration count (resuming from <stage>/last.pt when asked) and
    returns the path of its best checkpoint. `init` (stage -> state dict) seeds the branches.
    The stage runs in config.resolved_precision[stage] (fp32 when not resolved); with several
    `ranks`, each trains on its share of every batch and rank 0 writes the files."""
    trainer = StageTrainer(stage, config, train, val, run_dir, device, init, ranks)
    if resume and trainer.last_path.is_file():
        trainer.resume()
        if trainer.finished:
            ranks.barrier()
            return trainer.best_path if trainer.best_path.is_file() else trainer.last_path
    trainer.run()
    return trainer.finish()


class StageTrainer:
    """A stage's network, optimizer, RNG, miner and loop state, and the steps of its loop."""

    def __init__(self, stage, config, train, val, run_dir, device, init=None, ranks=ONE_PROCESS):
        self.stage, self.config, self.train = stage, config, train
        self.device, self.ranks = device, ranks
        self.scfg = getattr(config, stage)
        self.choice = stage_precision(config, stage)
        self.run_dir = Path(run_dir)
        self.last_path = self.run_dir / stage / "last.pt"
        self.best_path = self.run_dir / stage / "best.pt"
        self.pairs = _training_pairs(train, config, run_dir)
        self.validator = (
            Validator(val, config, self.choice) if val is not None and len(val) else None
        )
        self.model = _initial_model(stage, config, init)
        self.model.to(device)
        self.trained = ranks.wrap(self.model, device)  # averages the gradients over the ranks
        self.opt = _optimizer(config, self.scfg, self.model.parameters())
        self.rng = np.random.default_rng([config.seed, STAGES.index(stage)])
        self.miner = HardMiner(config.mining) if config.mining.enabled else None
        self.st = {
            "it": 0,
            "best": None,
            "best_it": None,
            "history": [],
            "mining_s": 0.0,
            "train_s": 0.0,
            "window": [],  # losses since the last log line (kept across a resume)
            "saved_it": None,
        }
        self.tb = _NoWriter()

    @property
    def finished(self):
        return self.st["it"] >= self.scfg.iterations

    def resume(self):
        """Continues from last.pt: the weights, optimizer, RNGs, miner and loop state."""
        self.st = checkpoint.resume_training(
            self.last_path, self.model, self.opt, self.rng, self.miner
        )
        logger.info(f"[{self.stage}] resumed at iteration {self.st['it']} from {self.last_path}")

    def run(self):
        """Trains from where the stage stands to its iteration count; TensorBoard on rank 0."""
        from torch.utils.tensorboard import (
            SummaryWriter,
        )  # seconds to import; only training uses it

        if self.ranks.main:
            self.tb = SummaryWriter(str(self.run_dir / "tb" / self.stage), purge_step=self.st["it"])
        try:
            while not self.finished:
                self._iteration()
        finally:
            self.tb.close()

    def _iteration(self):
        t0 = time.perf_counter()
        self._mine(t0)
        batch_loss = self._step()
        st = self.st
        st["it"] += 1
        st["train_s"] += time.perf_counter() - t0
        st["window"].append(batch_loss)
        it = st["it"]
        self.tb.add_scalar("train/loss", batch_loss, it)
        entry = self._progress(it)
        if self.validator is not None and self._due(it, self.config.val_every):
            entry = self._validate(it, entry)
        if entry is not None:
            st["history"].append(entry)
        if self._due(it, self.config.checkpoint_every):
            self.save_last()

    def _due(self, it, every):
        return it % every == 0 or it == self.scfg.iterations

    def _mine(self, t0):
        """A round of hard mining when the miner is due (its time counted from t0)."""
        if self.miner is None:
            return
        if self.miner.due():
            c = self.config
            stats = self.miner.mine(self.rng, self.pairs, self._describe, c.loss, c.alpha, c.m)
            for key, v in stats.items():
                self.tb.add_scalar(f"mining/{key}", v, self.st["it"])
            self.st["mining_s"] += time.perf_counter() - t0
        self.miner.tick()

    def _describe(self, indices):
        return describe_samples(
            self.model,
            self.train,
            indices,
            self.device,
            amp=precision.autocast(self.choice, self.device),
            ranks=self.ranks,
        )

    def _step(self):
        """One optimizer step on a balanced batch, drawn alike on every rank and trained on in
        shares; returns the whole batch's mean loss (TrainingDiverged where it is not finite)."""
        c = self.config
        ncols = 3 if c.loss == "triplet" else 2
        batch = compose_batch(self.rng, self.pairs, self.miner, self.scfg.batch_size, c.loss)
        items = self.ranks.share(batch)
        unique, inv = np.unique(items[:, :ncols], return_inverse=True)
        local = items.copy()
        local[:, :ncols] = inv.reshape(len(items), ncols)
        rows = padded(unique, ncols * len(items))
        images, grids = self.train.load(rows)
        seeds = sample_seeds(c.seed, STAGES.index(self.stage), self.st["it"], rows)
        images = augment(images, c.augment, seeds)
        with precision.autocast(self.choice, self.device):
            desc = self.trained(
                to_device(images, self.device, self.model.uses_images),
                to_device(grids, self.device, self.model.uses_grids),
            )
        # this share's mean, weighted so that the ranks' average is the whole batch's mean
        loss = item_losses(
            c.loss,
            desc[: len(unique)].float(),
            torch.from_numpy(local).to(self.device),
            c.alpha,
            c.m,
        ).mean() * (len(items) * self.ranks.world / len(batch))
        batch_loss = self.ranks.average(loss.item())
        if not math.isfinite(batch_loss):  # on every rank alike: they stop together
            raise self._diverged(batch_loss)
        self.opt.zero_grad(set_to_none=True)
        loss.backward()
        self.opt.step()
        return batch_loss

    def _diverged(self, batch_loss):
        saved = self.st["saved_it"]
        good = f"{self.last_path} (iteration {saved})" if saved is not None else "none written yet"
        return TrainingDiverged(
            f"[{self.stage}] the loss became {batch_loss} at iteration "
            f"{self.st['it'] + 1}; training stopped, last good checkpoint: {good}"
        )

    def _progress(self, it):
        """Every log_every iterations and at the end: the history entry of the iterations since
        the last one (logged); None in between."""
        if not self._due(it, self.config.log_every):
            return None
        st = self.st
        m = self.miner.last if self.miner else {}
        entry = {
            "it": it,
            "loss": float(np.mean(st["window"])),
            "k": m.get("k"),
            "n": m.get("n"),
            "zero_fraction": m.get("zero_fraction"),
            "mining_share": st["mining_s"] / max(st["train_s"], 1e-9),
        }
        st["window"].clear()
        logger.info(
            f"[{self.stage}] it {it}/{self.scfg.iterations} loss {entry['loss']:.4f} "
            f"k {entry['k']} n {entry['n']} zero-loss {_fmt(entry['zero_fraction'])} "
            f"mining {100 * entry['mining_share']:.0f}% "
            f"{st['train_s'] / it:.2f} s/it"
        )
        return entry

    def _validate(self, it, entry):
        """Validation at iteration `it`, added to the history entry; best.pt when it is the best
        so far."""
        v = self.validator(self.model, self.device, self.ranks)
        entry = {**(entry or {"it": it}), **v}
        for key, x in v.items():
            if x is not None:
                self.tb.add_scalar(f"val/{key.removeprefix('val_')}", x, it)
        logger.info(
            f"[{self.stage}] it {it} validation recall@1 {v['val_recall1']} loss {v['val_loss']}"
        )
        score = Validator.score(v)
        if self.st["best"] is None or score > tuple(self.st["best"]):
            self.st["best"], self.st["best_it"] = list(score), it
            if self.ranks.main:
                kwargs = model_kwargs(self.config, self.stage)
                checkpoint.save_best(self.best_path, self.model, v, it, kwargs)
        return entry

    def save_last(self):
        """last.pt and curves.png (by rank 0), recorded as the last good checkpoint."""
        self.st["saved_it"] = self.st["it"]
        if not self.ranks.main:
            return
        kwargs = model_kwargs(self.config, self.stage)
        checkpoint.save_training(
            self.last_path, self.model, self.opt, self.rng, self.miner, self.st, kwargs
        )
        curves.plot(
            self.last_path.parent / "curves.png",
            self.st["history"],
            f"{self.stage} ({self.run_dir})",
        )

    def finish(self):
        """best.pt where nothing was validated (the last model is the one), once every rank is
        done; returns its path."""
        st = self.st
        if self.ranks.main and not self.best_path.is_file():
            kwargs = model_kwargs(self.config, self.stage)
            checkpoint.save_best(self.best_path, self.model, None, st["it"], kwargs)
        self.ranks.barrier()  # the others read best.pt next (the composite stage, model.pt)
        logger.info(
            f"[{self.stage}] done: {st['it']} iterations in {st['train_s']:.0f} s "
            f"(mining {100 * st['mining_s'] / max(st['train_s'], 1e-9):.0f}%), best at "
            f"iteration {st['best_it']}: {self.best_path}"
        )
        return self.best_path


def _training_pairs(train, config, run_dir):
    """The training split's pairs; a DataError where it has no positive or no negative pair."""
    pairs = PairIndex(train.poses, train.groups, config.pairs)
    if pairs.num_positive_pairs == 0:
        raise DataError(
            run_dir,
            f"the training split has no positive pairs (< {config.pairs.positive_m} m "
            f"and < {config.pairs.positive_deg} deg apart, from different "
            f"traversals): need two or more traversals of the same route",
        )
    try:
        pairs.random_negatives(np.random.default_rng(0), 1)
    except ValueError as e:
        raise DataError(run_dir, f"the training split: {e}") from None
    return pairs


def _initial_model(stage, config, init):
    """The stage's network as training starts it: built after torch.manual_seed(seed), then
    the branches of `init` (branch -> state dict) and config.init_run's weights loaded."""
    torch.manual_seed(config.seed)
    model = build_model(**model_kwargs(config, stage))
    for name, state in (init or {}).items():
        getattr(model, name).load_state_dict(state)
    if config.init_run:
        load_pretrained(model, stage, config)
    return model


def _optimizer(config, stage_cfg, params):
    if config.optimizer == "adam":
        return torch.optim.Adam(params, lr=stage_cfg.lr, weight_decay=config.weight_decay)
    return torch.optim.SGD(params, lr=stage_cfg.lr, momentum=0.9, weight_decay=config.weight_decay)


class _NoWriter:
    """TensorBoard on the ranks other than 0: nothing written."""

    def add_scalar(self, *a):
        pass

    def close(self):
        pass


def _fmt(x):
    return "-" if x is None else f"{x:.2f}"
