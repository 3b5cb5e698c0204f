"""How risk critics read each source's states on the layouts held out of their training.

`train-critic --heldout-by task` holds out every k-th layout in the order the bags first
show them; this takes the same layouts from the same bags (given in the same order) and
judges each critic on each group of bags apart: the ROC AUC for a cost event within the
critic's horizon, the event rate against the mean predicted risk, the Brier score against
the constant's, and at each threshold the share of the steps within H of an event it flags
and of the others:

    python scripts/risk_by_source.py --critics wander=F1,combined=F2 \\
        --bags wander='runs/risk-bags4-wander/*/bag' --bags learned='runs/risk-bags4-learned/*/bag'
"""

from __future__ import annotations

import argparse
import glob
import sys
import warnings

import numpy as np

from cmaml_ros.bags.dataset import iter_episodes
from cmaml_ros.safety.risk import event_labels, load_risk_critic, roc_auc


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--critics", required=True, help="name=FILE,... (train-critic outputs)")
    ap.add_argument("--bags", action="append", required=True, help="name=GLOB, in training order")
    ap.add_argument("--heldout-every", type=int, default=5)
    ap.add_argument("--thresholds", default="0.5,0.2,0.05,0.02")
    args = ap.parse_args(argv)
    critics = dict(x.split("=", 1) for x in args.critics.split(","))
    groups = dict(x.split("=", 1) for x in args.bags)
    warnings.simplefilter("ignore")  # recovered bags say so once each; the figures stand
    eps = {
        g: [e for b in sorted(glob.glob(p)) for e in iter_episodes(b)] for g, p in groups.items()
    }
    if not all(eps.values()):
        ap.error(f"no episodes in {[g for g, e in eps.items() if not e]}")
    order = list(dict.fromkeys(e.task for g in groups for e in eps[g]))
    k = args.heldout_every
    held = set(order[k - 1 :: k])
    print(f"held-out layouts: {sorted(held)}")
    loaded = {n: load_risk_critic(p) for n, p in critics.items()}
    ts = [float(t) for t in args.thresholds.split(",")]
    print("| bags | critic | episodes | event rate | mean risk | AUC | Brier | constant's Brier | "
          + " | ".join(f"flagged at {t}: events / others" for t in ts) + " |")  # fmt: skip
    print("|---" * (8 + len(ts)) + "|")
    for g in groups:
        mine = [e for e in eps[g] if e.task in held]
        for n, c in loaded.items():
            y = np.concatenate([event_labels(e.cost, c.horizon) for e in mine]).astype(bool)
            r = np.concatenate([c.risk(e.obs, e.action) for e in mine])
            flags = [f"{np.mean(r[y] > t):.3f} / {np.mean(r[~y] > t):.4f}" for t in ts]
            print(f"| {g} | {n} | {len(mine)} | {y.mean():.4f} | {r.mean():.4f} | "
                  f"{roc_auc(r, y.astype(float)):.3f} | {np.mean((r - y) ** 2):.4f} | "
                  f"{np.mean((y.mean() - y) ** 2):.4f} | " + " | ".join(flags) + " |")  # fmt: skip
    return 0


if __name__ == "__main__":
    sys.exit(main())
