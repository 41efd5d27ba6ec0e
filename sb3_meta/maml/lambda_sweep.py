"""A λ sweep of E-MAML on KrazyWorld-v0: what chooses ``EMAML``'s default ``exploration_weight``.

    python -m sb3_meta.maml.lambda_sweep --timesteps 640000 --seeds 0 1 2 --workers 2 --out sweep.jsonl

    python -m sb3_meta.maml.lambda_sweep --at-init 4 --configs 1 same_task_1 lvc

Per seed, the untrained control (the same initial policy, the same one inner step on the held-out tasks) and
one run per configuration (``EMAML`` defaults otherwise, ``eval_freq=0``), evaluated at the end on the seed's
64 held-out tasks with the paper's test protocol. Every run logs the term's gradient statistics
(``train/exploration_grad_ratio``, ``train/exploration_snr``, ``train/maml_term_snr``), averaged here over the
meta-iterations. Finished runs are appended to ``--out`` (one JSON line each) and skipped when it is run again.
``--at-init N`` instead prints the term's statistics (and the mean |R̂_post − b|) at the initial policy of the
first seed, averaged over N meta-batches, without training.
"""

from __future__ import annotations

import argparse
import csv
import json
import math
import tempfile
from multiprocessing import get_context
from pathlib import Path
from typing import Any

import numpy as np

CONFIGS: dict[str, dict[str, Any]] = {
    "1": {"exploration_weight": 1.0},
    "paper": {"exploration_weight": "paper"},
    "0.03": {"exploration_weight": 0.03},
    "0": {"exploration_weight": 0.0},
    "paper_same_task": {"exploration_weight": "paper", "exploration_baseline": "same_task"},
    "lvc": {"exploration_weight": 1.0, "exploration_estimator": "lvc"},
    "same_task_1": {"exploration_weight": 1.0, "exploration_baseline": "same_task"},
}
STATISTICS = ("exploration_grad_ratio", "exploration_snr", "maml_term_snr", "exploration_weight")


def statistics_at_init(name: str, seed: int, batches: int, env_id: str) -> dict[str, float]:
    """The term's statistics at the initial policy, averaged over ``batches`` fresh meta-batches."""
    import torch as th

    th.set_num_threads(1)
    import krazy_gym  # noqa: F401  (registers the envs)
    from sb3_meta import EMAML

    model = EMAML("MlpPolicy", env_id, seed=seed, eval_freq=0, **CONFIGS[name])
    rows = []
    for _ in range(batches):
        data = model._collect_meta_batch(model._require_env(), model._sample_training_tasks(), 1, model._generator)
        assert data is not None
        loss, logs = model._meta_objective(data)
        loss.backward()  # the statistics arrive with the loss's backward pass
        model.policy.optimizer.zero_grad()
        rows.append(logs)
    keys = ("exploration_weight_abs", *STATISTICS)
    return {key: float(np.mean([row.get(key, math.nan) for row in rows])) for key in keys}


def run(job: tuple[str, int, int, str]) -> dict[str, Any]:
    import torch as th

    th.set_num_threads(1)
    from stable_baselines3.common.logger import configure

    import krazy_gym  # noqa: F401  (registers the envs)
    from sb3_meta import EMAML, evaluate_meta_policy

    name, seed, timesteps, env_id = job
    options = CONFIGS.get(name, {"exploration_weight": 0.0})
    model = EMAML("MlpPolicy", env_id, seed=seed, eval_freq=0, **options)
    result: dict[str, Any] = {"config": name, "seed": seed, "timesteps": 0 if name == "control" else timesteps}
    if name != "control":
        with tempfile.TemporaryDirectory() as folder:
            model.set_logger(configure(folder, ["csv"]))
            model.learn(timesteps)
            with open(Path(folder) / "progress.csv") as file:
                rows = list(csv.DictReader(file))
        for key in STATISTICS:
            values = [float(row[f"train/{key}"]) for row in rows if row.get(f"train/{key}", "") not in ("", "nan")]
            result[key] = float(np.mean(values)) if values else math.nan
    report = evaluate_meta_policy(model, model.held_out_tasks())
    result["pre_update_return"] = float(np.mean(report.pre_update_returns))
    result["post_update_return"] = float(np.mean(report.post_update_returns))
    return result


def summarize(results: list[dict[str, Any]]) -> str:
    """A Markdown table: per configuration the mean ± standard error over seeds."""
    control = {r["seed"]: r["post_update_return"] for r in results if r["config"] == "control"}
    lines = [
        "| λ | seeds | post-update return | gain over the untrained control | E/MAML grad ratio | E-term SNR "
        "| MAML-term SNR |",
        "|---|---|---|---|---|---|---|",
    ]

    def stat(values: list[float]) -> str:
        values = [v for v in values if not math.isnan(v)]
        if not values:
            return "—"
        se = np.std(values, ddof=1) / math.sqrt(len(values)) if len(values) > 1 else math.nan
        return f"{np.mean(values):.3f} ± {se:.3f}"

    for name in ["control", *CONFIGS]:
        rows = [r for r in results if r["config"] == name]
        if not rows:
            continue
        gains = [r["post_update_return"] - control[r["seed"]] for r in rows if r["seed"] in control]
        cells = [name, str(len(rows)), stat([r["post_update_return"] for r in rows]), stat(gains)]
        cells += [stat([r.get(key, math.nan) for r in rows]) for key in STATISTICS[:3]]
        lines.append("| " + " | ".join(cells) + " |")
    return "\n".join(lines)


def main(argv: list[str] | None = None) -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--timesteps", type=int, default=640_000)
    parser.add_argument("--seeds", type=int, nargs="+", default=[0, 1, 2])
    parser.add_argument("--configs", nargs="+", default=["1", "paper", "0.03", "0"], choices=list(CONFIGS))
    parser.add_argument("--env", default="KrazyWorld-v0")
    parser.add_argument("--workers", type=int, default=1)
    parser.add_argument("--out", type=Path, default=Path("lambda_sweep.jsonl"))
    parser.add_argument("--at-init", type=int, default=0, metavar="N", help="statistics at the initial policy")
    args = parser.parse_args(argv)
    if args.at_init:
        for name in args.configs:
            print(name, json.dumps(statistics_at_init(name, args.seeds[0], args.at_init, args.env)), flush=True)
        return
    done = [json.loads(line) for line in args.out.read_text().splitlines()] if args.out.exists() else []
    finished = {(r["config"], r["seed"]) for r in done}
    jobs = [("control", seed, args.timesteps, args.env) for seed in args.seeds]
    jobs += [(name, seed, args.timesteps, args.env) for seed in args.seeds for name in args.configs]
    jobs = [job for job in jobs if (job[0], job[1]) not in finished]
    with get_context("spawn").Pool(args.workers) as pool:
        for result in pool.imap_unordered(run, jobs):
            done.append(result)
            with open(args.out, "a") as file:
                file.write(json.dumps(result) + "\n")
            print(json.dumps(result), flush=True)
    print(summarize(done))


if __name__ == "__main__":
    main()
