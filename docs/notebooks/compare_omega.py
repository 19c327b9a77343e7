# ---
# jupyter:
#   jupytext:
#     formats: ipynb,py:percent
#     text_representation:
#       extension: .py
#       format_name: percent
#   kernelspec:
#     display_name: Python 3 (ipykernel)
#     language: python
#     name: python3
# ---

# %% [markdown]
# # ω against the episode length, from a notebook
#
# A small sweep of the conditioning weight ω launched on a running dashboard, waited for, pulled
# back as pandas frames and plotted with its 95% interval; then the verdict on "ω = 1 < ω = 0.5"
# (shorter episodes are better), judged on the server by `april.stats` as `april reproduce` judges
# the paper's claims. Every figure here is the server's: `compare()` is the Compare page's table,
# `claim()` the server's judgement; the notebook only arranges and draws them.
#
# The runs use the **smoke budget** (`april_client.SMOKE`: two iterations, three test episodes), so
# they finish in seconds and the numbers say nothing about APRiL; for a real comparison drop
# `overrides=SMOKE` (or use `preset="quick"`) and add seeds.
#
# Start a dashboard first (`april serve`, or `make run`); the client reads `APRIL_URL` (default
# http://127.0.0.1:8000) and `APRIL_TOKEN`.

# %%
import time

import matplotlib.pyplot as plt

import april_client as ac

client = ac.Client()
print(client, client.health())

# %% [markdown]
# ## Launch the sweep
# Two values of ω on two seeds: four perceived `reach` runs in one group, queued together (all or
# none: a refused point refuses the sweep, naming the field).

# %%
GROUP = f"omega-{time.strftime('%Y%m%d-%H%M%S')}"
OMEGAS, SEEDS = [0.5, 1.0], [0, 1]
ids = client.sweep(
    {"perception.omega": OMEGAS, "seed": SEEDS},
    base={"name": "omega", "input": "perceived"},
    overrides=ac.SMOKE,
    group=GROUP,
)
print(GROUP, ids)

# %% [markdown]
# ## Wait
# The bar follows the server's event stream (`GET /api/events`): it moves as the runs report their
# phases, no polling.

# %%
done = client.wait(ids, timeout=1800)
done[["id", "name", "omega", "seed", "status", "final/avg_len", "final/success", "duration_s"]]

# %% [markdown]
# ## The frames
# `runs()`: one row a run, the Runs page's columns, every final metric, then the config flattened.

# %%
runs = client.runs(group=GROUP)
print(runs.shape, "columns, e.g.:", [c for c in runs.columns if c.startswith("perception.")][:6])
runs[["id", "perception.n", "perception.m", "perception.omega", "seed", "final/avg_len", "started_at"]]

# %% [markdown]
# `metrics()`: a run's points as a long frame (step, key, value, time).

# %%
points = client.metrics(ids[0])
points.groupby("key").size().head(12)

# %% [markdown]
# `compare()`: the Compare page's table for the group, a row per setting, with the mean over seeds
# and the 95% bootstrap interval (over seeds × test episodes where every run stored the same ones).

# %%
table = client.compare(GROUP).sort_values("omega")
LEN = "final/avg_len"
table[
    [
        "omega",
        "runs",
        "seeds",
        f"{LEN}_mean",
        f"{LEN}_std",
        f"{LEN}_ci_low",
        f"{LEN}_ci_high",
        f"{LEN}_ci_episodes",
    ]
]

# %% [markdown]
# ## Mean episode length against ω, with the 95% band

# %%
fig, ax = plt.subplots(figsize=(5.5, 3.4))
ax.fill_between(
    table["omega"], table[f"{LEN}_ci_low"], table[f"{LEN}_ci_high"], alpha=0.25, label="95% interval"
)
ax.plot(table["omega"], table[f"{LEN}_mean"], marker="o", label=f"mean over {len(SEEDS)} seeds")
ax.set_xlabel("ω (weight of the conditioning loss)")
ax.set_ylabel("average episode length (steps)")
ax.set_title(f"{GROUP} (smoke budget: not a result)")
ax.legend()
fig.tight_layout()
plt.show()

# %% [markdown]
# At the smoke budget the policies barely train (two iterations), so the settings usually end level,
# and with two seeds the verdict below reads `too few seeds` (a claim needs 5 or more: the seed is the
# unit of replication): the notebook shows the path from a sweep to a verdict, not a finding.
#
# ## The verdict
# "ω = 1 < ω = 0.5" on the paired difference (seed s against seed s), judged by the server
# (`GET /api/compare/claim`, april.stats: a paired t-interval over the seeds): `holds` when the 95%
# interval of the difference lies below 0, `reversed` above, `not resolved` when it spans 0, `too few
# seeds` under 5 seeds whatever the interval.

# %%
by_omega = table.set_index("omega")
c = client.claim(by_omega.loc[1.0, "runs"], by_omega.loc[0.5, "runs"], label_a="ω = 1", label_b="ω = 0.5")
print(
    f"{c.claim}: difference {c.diff:+.2f} steps, 95% interval "
    f"[{c.ci_low:+.2f}, {c.ci_high:+.2f}], P(ω = 1 shorter) = {c.p_improve:.2f} over {c.seeds} seeds "
    f"→ {c.verdict}"
    if c.ci_low is not None
    else f"{c.claim}: difference {c.diff:+.2f} steps on one seed → {c.verdict}"
)
