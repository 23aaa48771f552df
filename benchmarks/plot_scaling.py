"""Log-log plot of the controller step against the degrees of freedom from a saved run:
``python benchmarks/plot_scaling.py RESULT.json [OUT.png]`` (default benchmarks/scaling.png)."""

from __future__ import annotations

import json
import sys
from pathlib import Path

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt
import numpy as np


def plot(result: dict, out: Path) -> Path:
    rows = result["scaling"]
    dof = np.array([r["dof"] for r in rows], dtype=float)
    fast = np.array([r["controller_step_us"] for r in rows])
    ref = np.array([r["reference_step_us"] for r in rows])
    fig, ax = plt.subplots(figsize=(6.0, 4.2))
    ax.loglog(dof, ref, "s-", label="NumPy reference")
    ax.loglog(dof, fast, "o-", label="fast (compiled terms + tasks, NumPy chain)")
    eel = result.get("controller_step_us", {})
    if eel:
        med = [s["median"] for s in eel.values()]
        ax.loglog([14] * len(med), med, "D", label="fast, whole step compiled (Eelume, 3 laws)")
    for p, style in ((2, ":"), (3, "--")):
        ax.loglog(dof, fast[-1] * (dof / dof[-1]) ** p, "k" + style, lw=0.8, label=f"O(n^{p})")
    for name, y in (("fast", fast), ("reference", ref)):
        slope = np.polyfit(np.log(dof[-3:]), np.log(y[-3:]), 1)[0] if len(dof) >= 3 else np.nan
        print(f"{name}: log-log slope over the largest sizes {slope:.2f}")
    ax.set_xlabel("degrees of freedom nv (snake with n joints: nv = n + 6)")
    ax.set_ylabel("controller step incl. allocation, median [us]")
    ax.set_title("Controller step cost vs degrees of freedom")
    ax.grid(True, which="both", alpha=0.3)
    ax.legend(fontsize=7)
    fig.tight_layout()
    fig.savefig(out, dpi=130)
    return out


if __name__ == "__main__":
    if len(sys.argv) < 2:
        sys.exit("usage: python benchmarks/plot_scaling.py RESULT.json [OUT.png]")
    res = json.loads(Path(sys.argv[1]).read_text())
    target = Path(sys.argv[2]) if len(sys.argv) > 2 else Path(__file__).parent / "scaling.png"
    print(plot(res, target))
