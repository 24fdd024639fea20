"""Task similarity between a source and a target task (paper Appendix F.1, Table "reconstruction error
and latent distance"), and its Pearson correlation with CPA's label accuracy over the task pairs.

What is computed, exactly (the paper gives no formulas; these are our reading):

* **Reconstruction error** (Ammar et al. 2014, "An automated measure of MDP similarity for transfer in
  RL"): a Gaussian-Bernoulli RBM (unit-variance Gaussian visibles, binary hiddens, CD-k on the free
  energy, Adam) is trained on the SOURCE task's transitions ``(s, a, s')``, each channel standardised
  with the source's mean and std (std floored at ``std_floor``: channels that are constant in the
  source, like a fixed goal, would otherwise divide by 0). The TARGET's transitions, standardised with
  the *same* source statistics, are reconstructed by one mean-field up-down pass
  ``v -> p(h|v) -> b + W p(h|v)``; a transition's error is its summed squared error over all channels,
  and the measure is the mean over the target's transitions, in the source's standardised units.
  Its scale depends on the floor, the channel count and the data, so the paper's ~5400 is not
  reproducible in scale; only the ordering over pairs and its correlation are comparable.
* **JSD**: the paper says the measure "employs the Jensen-Shannon distance" without saying how. We
  report, beside the error, the Jensen-Shannon distance (base 2, so in [0, 1]) between the histogram
  of per-transition errors of *held-out* source transitions (``holdout_fraction``, never seen by the
  RBM) and that of the target's transitions, over ``jsd_bins`` shared bins spanning both sets' log
  errors (errors are heavy-tailed; log bins keep the bulk resolved). 0 = the RBM finds the target as
  familiar as unseen source data, 1 = the two error distributions do not overlap.
* **Latent distance**: one VAE (MLP encoder/decoder, Gaussian latent of ``latent_dim``) per task on
  its ``(s, a)`` steps, standardised with *that task's own* statistics: a VAE is a function of its own
  standardised inputs, so any data it encodes goes through the same statistics (standardising the
  target with its own statistics would erase the very mean shift that makes tasks differ, and a joint
  standardisation would make a task's model depend on which pairs are listed). ``latent_distance`` is
  the Euclidean distance between the mean posterior mean of the source's steps and of the target's
  steps, both encoded by the SOURCE's VAE (two separately trained VAEs' latent spaces are not aligned,
  so comparing their latents would be meaningless). ``latent_distance_symmetric`` averages it with the
  same distance under the TARGET's VAE. The table's "Latent Distance" column is ``latent_distance``.

Each model's seed is ``seed + crc32(task)``: a task's RBM/VAE do not depend on which other pairs are
listed, and the same params give bit-identical numbers on CPU.
"""

from __future__ import annotations

import math
import zlib
from dataclasses import dataclass

import numpy as np
import torch
from torch import nn
from tqdm import tqdm

from pipeline.artifacts import Store
from pipeline.config import RBMConfig, TaskSimilarityConfig, VAEConfig

# Paper Appendix F.1 table: reconstruction error, latent distance, CPA accuracy (%)
PAPER_TABLE: dict[str, dict[str, float | None]] = {
    "button-press->window-open": {"reconstruction_error": 5437.5, "latent_distance": 2.19, "cpa_accuracy": 87.0},
    "button-press->door-close": {"reconstruction_error": 5446.1, "latent_distance": 2.66, "cpa_accuracy": 78.0},
    "button-press->drawer-open": {"reconstruction_error": 5262.3, "latent_distance": 2.54, "cpa_accuracy": 76.6},
    "button-press->sweep-into": {"reconstruction_error": 5656.1, "latent_distance": 2.52, "cpa_accuracy": 69.5},
    "faucet-close->window-open": {"reconstruction_error": 5491.3, "latent_distance": 2.23, "cpa_accuracy": 87.0},
    "faucet-close->door-close": {"reconstruction_error": 5443.3, "latent_distance": 2.70, "cpa_accuracy": 72.0},
    "faucet-close->drawer-open": {"reconstruction_error": 5292.0, "latent_distance": 2.54, "cpa_accuracy": 77.0},
    "faucet-close->sweep-into": {"reconstruction_error": 5691.6, "latent_distance": 2.55, "cpa_accuracy": 68.4},
    "square-mh->can-mh": {"reconstruction_error": None, "latent_distance": 3.82, "cpa_accuracy": 70.0},
    "square-mh->lift-mh": {"reconstruction_error": None, "latent_distance": 3.37, "cpa_accuracy": 63.2},
}
PAPER_PEARSON = {"reconstruction_error": -0.43, "latent_distance": -0.67}
MEASURES = ("reconstruction_error", "jsd", "latent_distance", "latent_distance_symmetric")


# ----------------------------------------------------------------------------- data


@dataclass(frozen=True)
class TaskData:
    """One task's transitions ``(s, a, s')`` and steps ``(s, a)`` (float64, raw units)."""

    task: str
    transitions: np.ndarray
    steps: np.ndarray
    obs_dim: int
    action_dim: int


def source_task_data(store: Store) -> TaskData:
    """Source store: observations (M, H, d), actions (M, H, a); s' exists for t < H-1 of each trajectory."""
    obs, act = np.asarray(store["observations"], np.float64), np.asarray(store["actions"], np.float64)
    trans = np.concatenate([obs[:, :-1], act[:, :-1], obs[:, 1:]], axis=-1).reshape(-1, 2 * obs.shape[-1] + act.shape[-1])
    steps = np.concatenate([obs, act], axis=-1).reshape(-1, obs.shape[-1] + act.shape[-1])
    return TaskData(store.attrs["task"], trans, steps, obs.shape[-1], act.shape[-1])


def target_task_data(store: Store) -> TaskData:
    """Target store: flat (N, d) steps; s' only where the next step is in the same episode."""
    obs, act = np.asarray(store["observations"], np.float64), np.asarray(store["actions"], np.float64)
    episode = np.asarray(store["episode_id"])
    same = np.flatnonzero(episode[:-1] == episode[1:])
    trans = np.concatenate([obs[same], act[same], obs[same + 1]], axis=-1)
    return TaskData(store.attrs["task"], trans, np.concatenate([obs, act], axis=-1), obs.shape[-1], act.shape[-1])


def unmeasurable_reason(source: TaskData, target: TaskData) -> str | None:
    """The RBM and the VAE take one input size: pairs of different dims have no measure."""
    if source.obs_dim != target.obs_dim:
        return f"not applicable (observation dims differ: {source.obs_dim} vs {target.obs_dim})"
    if source.action_dim != target.action_dim:
        return f"not applicable (action dims differ: {source.action_dim} vs {target.action_dim})"
    return None


def task_seed(seed: int, task: str, salt: str) -> int:
    """A per-task, per-model seed that does not depend on which pairs are listed."""
    return (seed + zlib.crc32(f"{task}/{salt}".encode())) % (2**31 - 1)


def subsample(rows: np.ndarray, max_rows: int, seed: int) -> np.ndarray:
    if len(rows) <= max_rows:
        return rows
    keep = np.sort(np.random.default_rng(seed).choice(len(rows), max_rows, replace=False))
    return rows[keep]


@dataclass(frozen=True)
class Standardiser:
    mean: np.ndarray
    std: np.ndarray

    @classmethod
    def fit(cls, rows: np.ndarray, std_floor: float) -> "Standardiser":
        return cls(rows.mean(axis=0), np.maximum(rows.std(axis=0), std_floor))

    def __call__(self, rows: np.ndarray) -> torch.Tensor:
        return torch.as_tensor((rows - self.mean) / self.std, dtype=torch.float32)


def _batches(data: torch.Tensor, batch_size: int, steps: int, generator: torch.Generator, desc: str):
    for _ in tqdm(range(steps), desc=desc, leave=False, mininterval=1.0):
        yield data[torch.randint(len(data), (min(batch_size, len(data)),), generator=generator)]


# ----------------------------------------------------------------------------- RBM


class GaussianBernoulliRBM(nn.Module):
    """Unit-variance Gaussian visibles v, binary hiddens h: E(v, h) = |v - b|^2 / 2 - c.h - v.W.h."""

    def __init__(self, visible: int, hidden: int, generator: torch.Generator):
        super().__init__()
        self.W = nn.Parameter(0.01 * torch.randn(visible, hidden, generator=generator))
        self.b = nn.Parameter(torch.zeros(visible))
        self.c = nn.Parameter(torch.zeros(hidden))

    def hidden_probs(self, v: torch.Tensor) -> torch.Tensor:
        return torch.sigmoid(v @ self.W + self.c)

    def free_energy(self, v: torch.Tensor) -> torch.Tensor:
        return 0.5 * ((v - self.b) ** 2).sum(-1) - nn.functional.softplus(v @ self.W + self.c).sum(-1)

    def gibbs(self, v: torch.Tensor, k: int, generator: torch.Generator) -> torch.Tensor:
        for _ in range(k):
            h = torch.bernoulli(self.hidden_probs(v), generator=generator)
            mean = h @ self.W.T + self.b
            v = mean + torch.randn(mean.shape, generator=generator)
        return v

    def reconstruct(self, v: torch.Tensor) -> torch.Tensor:
        """One mean-field up-down pass."""
        return self.hidden_probs(v) @ self.W.T + self.b


def train_rbm(data: torch.Tensor, cfg: RBMConfig, seed: int, desc: str = "rbm") -> GaussianBernoulliRBM:
    """CD-k: minimise F(v_data) - F(v_model) with the chain's end held fixed."""
    generator = torch.Generator().manual_seed(seed)
    rbm = GaussianBernoulliRBM(data.shape[1], cfg.hidden, generator)
    optimiser = torch.optim.Adam(rbm.parameters(), lr=cfg.lr)
    for batch in _batches(data, cfg.batch_size, cfg.steps, generator, desc):
        with torch.no_grad():
            negative = rbm.gibbs(batch, cfg.cd_k, generator)
        loss = rbm.free_energy(batch).mean() - rbm.free_energy(negative).mean()
        optimiser.zero_grad()
        loss.backward()
        optimiser.step()
    return rbm


def reconstruction_errors(rbm: GaussianBernoulliRBM, data: torch.Tensor) -> np.ndarray:
    """Per-row summed squared error of the mean-field reconstruction."""
    with torch.no_grad():
        return ((rbm.reconstruct(data) - data) ** 2).sum(-1).double().numpy()


def jensen_shannon_distance(a: np.ndarray, b: np.ndarray, bins: int) -> float:
    """JS distance (base 2, in [0, 1]) between histograms of two positive samples over shared log bins."""
    from scipy.spatial.distance import jensenshannon

    la, lb = np.log(np.maximum(a, 1e-12)), np.log(np.maximum(b, 1e-12))
    lo, hi = min(la.min(), lb.min()), max(la.max(), lb.max())
    if hi <= lo:  # all errors equal: identical point masses
        return 0.0
    edges = np.linspace(lo, hi, bins + 1)
    pa, pb = np.histogram(la, edges)[0].astype(float), np.histogram(lb, edges)[0].astype(float)
    return float(np.clip(jensenshannon(pa / pa.sum(), pb / pb.sum(), base=2), 0.0, 1.0))


@dataclass
class SourceModel:
    """A source's RBM, its standardiser and the errors of its held-out transitions."""

    rbm: GaussianBernoulliRBM
    standardise: Standardiser
    heldout_errors: np.ndarray


def fit_source_rbm(source: TaskData, cfg: TaskSimilarityConfig, seed: int) -> SourceModel:
    rows = subsample(source.transitions, cfg.max_transitions, task_seed(seed, source.task, "rbm-subsample"))
    order = np.random.default_rng(task_seed(seed, source.task, "rbm-holdout")).permutation(len(rows))
    n_held = max(1, int(round(cfg.holdout_fraction * len(rows))))
    held, train = rows[order[:n_held]], rows[order[n_held:]]
    standardise = Standardiser.fit(train, cfg.std_floor)
    rbm = train_rbm(standardise(train), cfg.rbm, task_seed(seed, source.task, "rbm"), desc=f"rbm {source.task}")
    return SourceModel(rbm, standardise, reconstruction_errors(rbm, standardise(held)))


def reconstruction_measures(model: SourceModel, target: TaskData, cfg: TaskSimilarityConfig, seed: int) -> dict[str, float]:
    rows = subsample(target.transitions, cfg.max_transitions, task_seed(seed, target.task, "rbm-subsample"))
    errors = reconstruction_errors(model.rbm, model.standardise(rows))
    return {"reconstruction_error": float(errors.mean()),
            "jsd": jensen_shannon_distance(model.heldout_errors, errors, cfg.jsd_bins),
            "source_heldout_error": float(model.heldout_errors.mean())}


# ----------------------------------------------------------------------------- VAE


class VAE(nn.Module):
    def __init__(self, inputs: int, cfg: VAEConfig):
        super().__init__()
        self.encoder = nn.Sequential(nn.Linear(inputs, cfg.hidden), nn.ReLU(), nn.Linear(cfg.hidden, 2 * cfg.latent_dim))
        self.decoder = nn.Sequential(nn.Linear(cfg.latent_dim, cfg.hidden), nn.ReLU(), nn.Linear(cfg.hidden, inputs))

    def posterior(self, x: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        mean, log_var = self.encoder(x).chunk(2, dim=-1)
        return mean, log_var.clamp(-10.0, 10.0)

    def loss(self, x: torch.Tensor, beta: float, generator: torch.Generator) -> torch.Tensor:
        mean, log_var = self.posterior(x)
        z = mean + torch.exp(0.5 * log_var) * torch.randn(mean.shape, generator=generator)
        recon = ((self.decoder(z) - x) ** 2).sum(-1)  # Gaussian decoder of unit variance (up to constants)
        kl = 0.5 * (mean**2 + log_var.exp() - 1.0 - log_var).sum(-1)
        return (recon + beta * kl).mean()


@dataclass
class TaskVAE:
    vae: VAE
    standardise: Standardiser

    def mean_latent(self, steps: np.ndarray) -> np.ndarray:
        """The mean over rows of the posterior mean."""
        with torch.no_grad():
            return self.vae.posterior(self.standardise(steps))[0].mean(0).double().numpy()


def fit_task_vae(task: TaskData, cfg: TaskSimilarityConfig, seed: int) -> TaskVAE:
    rows = subsample(task.steps, cfg.max_transitions, task_seed(seed, task.task, "vae-subsample"))
    standardise = Standardiser.fit(rows, cfg.std_floor)
    generator = torch.Generator().manual_seed(task_seed(seed, task.task, "vae"))
    torch.manual_seed(task_seed(seed, task.task, "vae-init"))  # nn.Linear initialises from the global RNG
    vae = VAE(rows.shape[1], cfg.vae)
    optimiser = torch.optim.Adam(vae.parameters(), lr=cfg.vae.lr)
    data = standardise(rows)
    for batch in _batches(data, cfg.vae.batch_size, cfg.vae.steps, generator, f"vae {task.task}"):
        loss = vae.loss(batch, cfg.vae.beta, generator)
        optimiser.zero_grad()
        loss.backward()
        optimiser.step()
    return TaskVAE(vae, standardise)


def latent_distance(model: TaskVAE, a: np.ndarray, b: np.ndarray) -> float:
    """Euclidean distance between the mean posterior means of steps ``a`` and ``b`` under one VAE."""
    return float(np.linalg.norm(model.mean_latent(a) - model.mean_latent(b)))


def latent_measures(source_vae: TaskVAE, target_vae: TaskVAE, source: TaskData, target: TaskData,
                    cfg: TaskSimilarityConfig, seed: int) -> dict[str, float]:
    src = subsample(source.steps, cfg.max_transitions, task_seed(seed, source.task, "vae-subsample"))
    tgt = subsample(target.steps, cfg.max_transitions, task_seed(seed, target.task, "vae-subsample"))
    under_source = latent_distance(source_vae, src, tgt)
    return {"latent_distance": under_source,
            "latent_distance_symmetric": 0.5 * (under_source + latent_distance(target_vae, src, tgt))}


# ----------------------------------------------------------------------------- correlation


def pearson(xs: list[float], ys: list[float]) -> float | str:
    """Pearson's r, or a reason string when it is undefined."""
    if len(xs) < 3:
        return "n/a (needs >= 3 pairs)"
    x, y = np.asarray(xs, float), np.asarray(ys, float)
    if _constant(x) or _constant(y):  # e.g. a JSD saturated at 1 for every pair
        return "n/a (a constant column)"
    from scipy.stats import pearsonr

    return float(pearsonr(x, y)[0])


def _constant(values: np.ndarray) -> bool:
    return bool(np.ptp(values) <= 1e-9 * max(1.0, float(np.abs(values).max())))


def correlations(rows: list[dict]) -> dict[str, float | str]:
    """Pearson of CPA accuracy vs each measure over the pairs that have both."""
    out: dict[str, float | str] = {}
    for measure in MEASURES:
        usable = [r for r in rows if isinstance(r.get(measure), float) and isinstance(r.get("cpa_accuracy"), float)]
        out[measure] = pearson([r["cpa_accuracy"] for r in usable], [r[measure] for r in usable])
        out[f"{measure}_pairs"] = len(usable)
    return out


def set_threads(threads: int) -> None:
    if threads > 0:
        torch.set_num_threads(threads)


def is_number(value) -> bool:
    return isinstance(value, float) and math.isfinite(value)


# ----------------------------------------------------------------------------- report


def build_report(rows: list[dict], params: dict) -> dict:
    return {"params": params, "table_latent_distance": "latent_distance (both sets encoded by the source's VAE)",
            "pairs": rows, "pearson": correlations(rows), "paper_pearson": PAPER_PEARSON}


def format_value(value, digits: int) -> str:
    return f"{value:.{digits}f}" if isinstance(value, float) else ("-" if value is None else str(value))


def render_markdown(report: dict) -> str:
    """The report as a Markdown table with the paper's values beside, and the Pearson table."""
    lines = ["# Task similarity vs CPA accuracy (paper Appendix F.1)", "",
             "RE: mean RBM reconstruction error of the target's (s, a, s') under the source's RBM "
             "(source-standardised units); JSD: Jensen-Shannon distance between the per-transition error "
             "histograms of held-out source and target transitions; LD: latent distance under the source's "
             "VAE (the table's column); LD sym: averaged with the target's VAE. CPA acc. from "
             "<labels-dir>/<source>-<target>-cpa.json. The paper's RE scale is not reproducible; compare orderings.", "",
             "| Source | Target | RE | JSD | LD | LD sym | CPA acc. (%) | paper RE | paper LD | paper CPA acc. (%) |",
             "|---|---|---:|---:|---:|---:|---:|---:|---:|---:|"]
    fmt = format_value
    for row in report["pairs"]:
        paper = row["paper"] or {}
        acc = row["cpa_accuracy"]
        cells = ([row["reason"]] + [""] * 3) if not row["applicable"] else \
            [fmt(row["reconstruction_error"], 1), fmt(row["jsd"], 3), fmt(row["latent_distance"], 2),
             fmt(row["latent_distance_symmetric"], 2)]
        lines.append("| " + " | ".join([row["source"], row["target"], *cells,
                                        fmt(None if acc is None else 100 * acc, 1),
                                        fmt(paper.get("reconstruction_error"), 1), fmt(paper.get("latent_distance"), 2),
                                        fmt(paper.get("cpa_accuracy"), 1)]) + " |")
    pearson = report["pearson"]
    lines += ["", "| Pearson r (CPA acc. vs ...) | ours | pairs | paper |", "|---|---:|---:|---:|"]
    for measure in ("reconstruction_error", "jsd", "latent_distance", "latent_distance_symmetric"):
        lines.append(f"| {measure} | {fmt(pearson[measure], 3)} | {pearson[f'{measure}_pairs']} | "
                     f"{fmt(report['paper_pearson'].get(measure), 2)} |")
    return "\n".join(lines) + "\n"
