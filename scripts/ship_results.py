"""Copy the policies of reported runs into aec_events/pretrained/ and print the README table.

    python scripts/ship_results.py NAME=RUN_DIR [NAME=RUN_DIR ...]

Each RUN_DIR is an `aec-events train --out` folder; the policy file is written anew from its
checkpoint.pt to aec_events/pretrained/NAME.pt and re-evaluated on the paper's grid (no figure
is typed by hand); its picture goes to docs/NAME.png.
"""
import json
import sys
from pathlib import Path

from aec_events import evaluate, load_policy
from aec_events.embedded import EmbeddedTrainer
from aec_events.plots import plot_policies
from aec_events.policy_file import save_policy

root = Path(__file__).resolve().parents[1]
dest = root / "aec_events" / "pretrained"
results = json.loads((dest / "results.json").read_text()) if (dest / "results.json").exists() else {}
for item in sys.argv[1:]:
    name, run = item.split("=", 1)
    save_policy(EmbeddedTrainer.resume(Path(run) / "checkpoint.pt"), dest / f"{name}.pt")
    policy = load_policy(dest / f"{name}.pt")
    (root / "docs").mkdir(exist_ok=True)
    plot_policies(policy, root / "docs" / f"{name}.png")
    results[name] = evaluate(policy)
(dest / "results.json").write_text(json.dumps(results, indent=2))

print("| run | Cs RMSE (zero torsion, visited) | Cs f | Cg RMSE (zero torsion, visited) | Cg f | iterations | to 0.5 deg | wall s | it/s |")
print("|---|---|---|---|---|---|---|---|---|")
for name, r in results.items():
    cs, cg, t = r["cycloversion"], r["cyclovergence"], r.get("train", {})
    print(f"| `{name}` | {cs['rmse_deg']:.2f} ({cs['zero_torsion_rmse_deg']:.2f}, {cs.get('visited_rmse_deg', float('nan')):.2f}) "
          f"| {cs['fit']['f']:+.2f} | {cg['rmse_deg']:.2f} ({cg['zero_torsion_rmse_deg']:.2f}, {cg.get('visited_rmse_deg', float('nan')):.2f}) "
          f"| {cg['fit']['f']:+.2f} | {t.get('iterations', '?')} | {r.get('iterations_to_rmse_0.5') or '-'} "
          f"| {t.get('wall_seconds', float('nan')):.0f} "
          f"| {t.get('iterations_per_second', float('nan')):.0f} |")
