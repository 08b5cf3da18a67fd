# %% [markdown]
# # AgentComm-Bench from Python
#
# The notebook version of `agentcomm up --task search --loss 0.8`, in process (a second or
# two): FullComm against ResilientComm and the no-communication floor, clean and under 80 %
# packet loss, 30 episodes each.  Each `# %%` cell runs as a notebook cell (Jupyter, VS Code)
# or top to bottom as a script: `python docs/examples/notebook.py [OUTPUT_DIR]`.

# %%
import sys
from pathlib import Path

from agentcomm import api

out = Path(sys.argv[1] if len(sys.argv) > 1 else "results/notebook")

res = api.bench(task="search", method=["full", "resilient", "no-comm"], loss=0.8)
summary = res.summary  # a pandas DataFrame (a dict of columns without pandas)
print(summary[["method", "condition", "mean", "ci95", "npd"]]
      if hasattr(summary, "loc") else summary)

# %% [markdown]
# `mean` is the % of targets found, `ci95` the half-width of its 95 % confidence interval and
# `npd` how much of the clean score the loss cost, in %.

# %%
if hasattr(summary, "loc"):
    lossy = summary[summary.impairment != "clean"].set_index("method")
    print(f"under 80 % loss FullComm loses {lossy.loc['full', 'npd']:.0f} % of its clean score, "
          f"ResilientComm {lossy.loc['resilient', 'npd']:.0f} %")

# %% [markdown]
# The same settings as the command line, validated the same way: a typo is a
# `SettingsError` naming the fix, before anything runs.

# %%
try:
    api.settings(task="search", loss=8)
except api.SettingsError as exc:
    print("refused:", exc)

# %% [markdown]
# Figures of this result set (PNG and SVG), and the files `agentcomm report` reads.

# %%
files = res.figures(out / "figures")
res.save(out / "results", force=True)
print("figures:", ", ".join(str(p) for paths in files.values() for p in paths))
print(f"next: agentcomm report {out / 'results'}")

# %% [markdown]
# A sweep: 11 severities of loss, the robustness curves of every method.

# %%
sweep = api.bench(task="nav", method=["full", "resilient"], sweep="loss", episodes=10)
fig = sweep.plot()  # a matplotlib Figure: shown inline in a notebook
fig.savefig(out / "figures" / "nav-loss.png", dpi=100)
