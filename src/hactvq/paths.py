"""Where each stage's outputs live. One place, so stages, dvc.yaml and reports agree."""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path


@dataclass(frozen=True)
class Paths:
    task: str
    dist: str
    model: str | None = None  # trained model: act, act_vq, hact, hact_vq
    variant: str | None = None  # evaluated variant: also hact_vq_argmax, hact_vq_paper
    train_seed: int | None = None  # one of experiment.train_seeds
    root: Path = Path(".")

    @property
    def dataset(self) -> str:
        return f"{self.task}-{self.dist}"

    @property
    def seed(self) -> int:
        """The training seed, which every trained model's paths name."""
        if self.train_seed is None:
            raise ValueError("a trained model's paths need its training seed (--train-seed)")
        return self.train_seed

    @property
    def run(self) -> str:
        """One trained model: `<task>-<dist>-<model>-s<seed>`."""
        return f"{self.dataset}-{self.model}-s{self.seed}"

    # data
    @property
    def demos(self) -> Path:
        return self.root / "data" / "demos" / f"{self.dataset}.zarr"

    @property
    def labeled(self) -> Path:
        return self.root / "data" / "labeled" / f"{self.dataset}.zarr"

    @property
    def codes(self) -> Path:
        return self.root / "data" / "codes" / f"{self.run}.zarr"

    # models
    @property
    def model_dir(self) -> Path:
        return self.root / "models" / self.run

    # Each level's finished model, its weights and its JSON config: the one format, what
    # hactvq.load_policy reads (models/pretrained.py's names).
    @property
    def gcact_weights(self) -> Path:
        return self.model_dir / "gcact.safetensors"

    @property
    def gcact_config(self) -> Path:
        return self.model_dir / "gcact.json"

    @property
    def high_weights(self) -> Path:
        return self.model_dir / "high.safetensors"

    @property
    def high_config(self) -> Path:
        return self.model_dir / "high.json"

    # Resumable checkpoints of a training in progress: outside every DVC output and dependency
    # (`models/<run>` is one of evaluate's), so DVC neither deletes nor hashes them.
    @property
    def resume_dir(self) -> Path:
        return self.root / "models" / ".checkpoints" / self.run

    @property
    def gcact_resume(self) -> Path:
        return self.resume_dir / "gcact.pt"

    @property
    def high_resume(self) -> Path:
        return self.resume_dir / "high.pt"

    # metrics and figures
    @property
    def demo_metrics(self) -> Path:
        return self.root / "reports" / "metrics" / "generate_demos" / f"{self.dataset}.json"

    @property
    def label_metrics(self) -> Path:
        return self.root / "reports" / "metrics" / "label_time" / f"{self.dataset}.json"

    @property
    def speed_figure(self) -> Path:
        return self.root / "reports" / "figures" / f"speeds-{self.dataset}.png"

    def train_curve(self, stage: str) -> Path:
        """The training loss (and codebook usage) at every logged step: a DVC plot."""
        return self.root / "reports" / "curves" / stage / "train" / f"{self.run}.json"

    def val_curve(self, stage: str) -> Path:
        """The validation loss at every validation pass: a DVC plot."""
        return self.root / "reports" / "curves" / stage / "val" / f"{self.run}.json"

    def train_metrics(self, stage: str) -> Path:
        return self.root / "reports" / "metrics" / stage / f"{self.run}.json"

    @property
    def eval_cell(self) -> str:
        """One evaluation: `<task>-<dist>-<variant>-s<seed>`."""
        return f"{self.dataset}-{self.variant}-s{self.seed}"

    @property
    def eval_json(self) -> Path:
        return self.root / "reports" / "eval" / f"{self.eval_cell}.json"

    def runtime(self, stage: str) -> Path:
        """Wall time, throughput, latency and the MLflow run of a stage: the figures that differ
        from run to run, kept out of the hashed outputs and the stable metrics files."""
        if self.variant is not None:
            cell = self.eval_cell
        elif self.model is not None:
            cell = self.run
        else:
            cell = self.dataset
        return self.root / "reports" / "runtime" / stage / f"{cell}.json"


# What the report stage reads and writes (dvc.yaml's report stage lists the same paths).
EVAL_DIR = Path("reports") / "eval"
METRICS_DIR = Path("reports") / "metrics"
RUNTIME_DIR = Path("reports") / "runtime"
FIGURES_DIR = Path("reports") / "figures"  # Fig. 3, from label_time
CODES_DIR = Path("data") / "codes"
REPORT_MD = Path("reports") / "README.md"
REPORT_FIGURES = Path("reports") / "report_figures"  # Fig. 4 and 5: apart from its inputs
REPORT_RUNTIME = Path("reports") / "report_runtime.json"  # outside RUNTIME_DIR, a report input
# What `dvc metrics show` and `dvc exp show` show: success, its interval and the time cost of
# every (task, dist, variant), written by the report (the detail stays in EVAL_DIR, METRICS_DIR).
REPORT_SUMMARY = Path("reports") / "summary.json"
CURVES_DIR = Path("reports") / "curves"  # every run's learning curves, from the training stages
REPORT_PLOTS = Path("reports") / "plots"  # the curves of the sweep's runs, side by side
