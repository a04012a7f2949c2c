# ---
# jupyter:
#   jupytext:
#     text_representation:
#       extension: .py
#       format_name: percent
#       format_version: '1.3'
#       jupytext_version: 1.19.8
#   kernelspec:
#     display_name: Python 3
#     language: python
#     name: python3
# ---

# %% [markdown]
# # 08 · The benchmark: Table II on 2000 held-out cases
#
# Six controllers — the MPC expert, a reactive CBF-QP, BC-MLP, DDPM-100, DDIM-8 and PIER-Flow — drive
# the **same** 2000 scenarios of the evaluation family.  The evaluation seeds are disjoint from the
# training seeds (`config.SEED_BASE`), so no learned policy has seen any of these cases.
#
# **Outcomes.** Each episode ends in exactly one outcome, checked after every 0.05 s step in this order:
#
# * *collision* — the robot disk (radius $R_{rob}=0.2$ m) touches an obstacle disk at any instant of
#   the step (both move linearly over a step, so the closest approach is found in closed form: a
#   *swept* check that a fast pass-through cannot slip through);
# * *success* — the robot centre is within 0.1 m of the goal;
# * *timeout* — the protocol's time limit has passed (7.75 s under the `paper` protocol; below).
#   A timeout while standing still for the last 3 s is flagged *frozen* (the CBF's "freezing
#   robot"); the others are *slow* (still moving, e.g. escorted around an obstacle).
#
# **Metrics.** Rates are fractions of the $n$ episodes with a 95 % Wilson score interval
# $$\frac{\hat p + \frac{z^2}{2n} \pm z\sqrt{\frac{\hat p(1-\hat p)}{n} + \frac{z^2}{4n^2}}}{1 + \frac{z^2}{n}},\qquad z = 1.96;$$
# the minimum clearance is the mean over episodes of the smallest surface distance of the episode;
# the latency is the single-query decision time of the latency protocol (`pierflow.eval.latency`): warm
# up, then time `controller.plan(view)` along the controller's own closed-loop episodes.
#
# **How it runs fast.** Learned controllers step all episodes in lockstep with one batched network call
# per planning instant (`sim.run_batch`); MPC and CBF episodes run in parallel processes.  Batching is
# only an evaluation speed-up: latency is measured single-query, beside the run.

# %%
# pierflow: the shared header of every chapter
# %matplotlib inline
import numpy as np
import matplotlib.pyplot as plt
import pierflow
from pierflow import book
book.setup()

# %% [markdown]
# ## The protocol: recovering a rule the paper does not state
#
# Table II reports timeouts, but the paper never says after how long an episode times out.  That
# number decides the table: a lenient limit turns every slow success into a success and hides exactly
# the failures that separate the methods.  How can a reproduction recover it honestly?
#
# * **No controller sees the limit.** An episode run under a long limit can be re-scored exactly under
#   any shorter one: a success or collision after the new limit becomes a timeout at it
#   (`calibrate.rescore`; `tests/test_protocol.py` checks that this equals running under the shorter limit).
# * **Calibrate on the rows that do not learn, on cases that are not reported.**  We run the MPC expert
#   and the CBF once on 1000 *validation*-family cases with a 15 s limit, and pick the limit on a 0.25 s
#   grid whose MPC and CBF success and timeout rates lie closest to the paper's.  No learned controller's
#   row and no evaluation case is looked at, so the choice cannot flatter PIER-Flow.
#
# The rule and its result are frozen as one named object, `pierflow.env.protocol.PAPER`; every results
# file and dataset records it.  `python -m pierflow calibrate --episodes 1000 --out ... --figure ...` made
# the shipped table.

# %%
import json
from pathlib import Path
from IPython.display import Markdown, display
from pierflow.config import DATA_DIR
from pierflow.env import protocol as protocols
from pierflow.eval import bench, calibrate
from pierflow.viz import eval as viz_bench

print(protocols.PAPER)
cal_path = DATA_DIR / "results" / calibrate.CALIBRATION_FILE
cal = json.loads(cal_path.read_text()) if cal_path.exists() else None
if cal is not None:
    display(Markdown(viz_bench.calibration_markdown(cal)))
    viz_bench.figure_calibration(cal);

# %% [markdown]
# What the limit does to the first reproduction's Table II, which ran under a lenient 15 s
# (`lenient-15s`, kept so that old numbers stay reproducible): re-scored at shorter limits, the MPC and
# CBF rows move onto the paper's around the calibrated limit, and the learned rows lose their slow tail.

# %%
if Path(bench.SHIPPED_LENIENT).exists():
    old = bench.load_results(bench.SHIPPED_LENIENT)
    names = [n for n in ("mpc", "cbf", "bc", "pierflow") if n in old["controllers"]]
    table = calibrate.protocol_table(old, limits=(15.0, 8.0, 7.75, 7.5, 7.25), names=names)
    display(Markdown(viz_bench.rescore_markdown(table, names)))

# %% [markdown]
# ## The shipped run
#
# `data/results/benchmark.json` is Table II of the full pipeline run under the `paper` protocol
# (`python -m pierflow reproduce --profile full`; `data/results/reproduce_full.json` lists its
# steps).  Beside the paper's six rows it has the expert without its multi-start
# (`mpc-single-start`, the paper's expert has no such trick) and the first reproduction's CBF with
# half the margin (`cbf-half-margin`).

# %%
shipped = bench.load_results(bench.SHIPPED) if Path(bench.SHIPPED).exists() else None
if shipped is None:
    print(f"{bench.SHIPPED} is missing: the full pipeline makes it, with every other shipped file:\n"
          "  python -m pierflow reproduce --profile full --ship")
else:
    display(Markdown(viz_bench.markdown_table(shipped, shield=False)))     # the filter's table: below

# %% [markdown]
# Success against latency, on a log scale: the further up and left, the better.  The crosses are the
# paper's numbers (an RTX 3090 workstation; ours are measured on this machine's CPU).  The right panel
# splits the failures: collisions, timeouts, and frozen timeouts.

# %%
if shipped is not None:
    viz_bench.figure_benchmark(shipped);

# %% [markdown]
# ## How sure are we?  Wilson intervals and the number of episodes
#
# With 2000 episodes a success rate near 98 % is known to within about ±0.6 percentage points.  Two
# controllers whose intervals overlap are not clearly different.  How many episodes would it take to
# separate the paper's PIER-Flow (98.85 %) from its MPC (97.45 %)?

# %%
from pierflow.eval.stats import wilson

for n in (100, 500, 2000, 10000):
    a, b = wilson(round(0.9885 * n), n), wilson(round(0.9745 * n), n)
    print(f"n = {n:>5}: PIER-Flow {a}, MPC {b}, separated: {a[0] > b[1]}")

# %% [markdown]
# ## A live benchmark
#
# The same code on a few cases (quick mode: eight; otherwise 200).  Controllers whose weights are
# missing are skipped with a note.  In quick mode DDPM is left out: its 100 network calls per decision
# make even eight episodes take minutes on a CPU (that cost is the point of the paper).  Each line reports the outcomes, the clearance, the single-query
# latency and the wall time of the evaluation.

# %%
names = bench.available(book.scale(["pierflow", "mpc", "cbf", "bc", "ddpm", "ddim"],
                                    ["pierflow", "mpc", "cbf", "bc", "ddim"]))
cases, source = bench.evaluation_suite(book.scale(200, 8), seed=0)
live = bench.run(names, cases, source, workers=2, latency_queries=book.scale(200, 25), progress=False)
display(Markdown(viz_bench.markdown_table(live, paper=False)))

# %%
viz_bench.figure_benchmark(live);

# %% [markdown]
# ## Looking at the failures
#
# A rate says how often; a picture says why.  We replay failed episodes of one controller and draw
# them: the robot's path, the obstacles' tracks, the outcome.  A replay runs one episode alone and
# repeats the recorded outcome, for two reasons.  PIER-Flow's latent bank is fixed, and the
# benchmark's lockstep batch made every decision as a single query would (for int8 that needs care:
# dynamic quantisation sets its range per call, so a batched call quantises each query on its own
# range, `ort_backend.Int8Session`).  DDPM and DDIM draw fresh noise, and each row of the batch draws
# it from its own episode's seeded stream, in the order a lone episode does.  Take the shipped run
# when it exists, else the live one.

# %%
doc = shipped or live
for name in viz_bench.ordered(doc["controllers"]):
    fails = viz_bench.failed_episodes(doc, name)
    print(f"{viz_bench.label(name):>10}: {len(fails)} failed -", ", ".join(
        f"{r['scenario']} ({r['outcome']})" for r in fails[:4]), "..." if len(fails) > 4 else "")

# %%
if "mpc" in doc["controllers"]:
    for name in viz_bench.ordered(doc["controllers"]):
        if name != "mpc":
            print(f"{viz_bench.label(name):>10} vs MPC (outcome, MPC outcome): {viz_bench.cross_outcomes(doc, name, 'mpc')}")

# %%
who = next((n for n in ("pierflow", "bc", "ddim", "mpc", "cbf") if n in names and viz_bench.failed_episodes(doc, n)), None)
if who is None:
    print("no failed episodes to show")
else:
    rows = viz_bench.failed_episodes(doc, who)[:book.scale(6, 3)]
    cases_f, results_f = bench.rerun(rows, who, protocol=doc["protocol"].get("name", "lenient-15s"))
    print(f"{viz_bench.label(who)}: replayed outcomes", [r.outcome for r in results_f],
          "recorded", [r["outcome"] for r in rows])
    viz_bench.draw_failures(cases_f, who, results_f);

# %% [markdown]
# The same cases under the expert: does the MPC get through where the learned policy did not?  A case
# the expert fails too is hard; one it solves points at a gap in what was learned.

# %%
if who is not None and "mpc" in names and who != "mpc":
    _, results_mpc = bench.rerun(rows, "mpc", protocol=doc["protocol"].get("name", "lenient-15s"))
    print("MPC on the same cases:", [r.outcome for r in results_mpc])
    viz_bench.draw_failures(cases_f, "mpc", results_mpc);

# %% [markdown]
# ## The safety-filter column
#
# Beyond the paper: every learned row also runs behind the safety filter of chapter 06
# (`load_controller("<name>-shielded")`, `pierflow.policies.shield`), which passes each executed command
# through the CBF's QP at 20 Hz.  Counts of episodes, without and with the filter, the share of executed
# commands it changed, and what it adds to a decision's latency.

# %%
if any(n.endswith("-shielded") for n in doc["controllers"]):
    display(Markdown(viz_bench.shield_markdown(doc)))
else:
    print("this results file has no shielded rows; the live rows below show the filter on a few cases")
    shielded = bench.run(["pierflow", "pierflow-shielded"], cases, source, latency_queries=book.scale(200, 25),
                         progress=False, log=None)
    display(Markdown(viz_bench.shield_markdown(shielded)))

# %% [markdown]
# ### The episodes the filter saved
#
# PIER-Flow's collisions in the table, replayed alone twice: as recorded, and with the same policy behind
# the filter.  First the recorded collisions, then the same cases behind the filter.

# %%
hits = [r for r in viz_bench.failed_episodes(doc, "pierflow") if r["outcome"] == "collision"][:book.scale(6, 2)]
if not hits:
    print("PIER-Flow did not collide in this results file: nothing to save")
else:
    proto_name = doc["protocol"].get("name", "lenient-15s")
    cases_c, plain_c = bench.rerun(hits, "pierflow", protocol=proto_name)
    _, saved_c = bench.rerun(hits, "pierflow-shielded", protocol=proto_name)
    print("without the filter:", [r.outcome for r in plain_c])
    print("with the filter:   ", [r.outcome for r in saved_c])
    viz_bench.draw_failures(cases_c, "pierflow", plain_c);
    viz_bench.draw_failures(cases_c, "pierflow-shielded", saved_c);

# %% [markdown]
# ## Beyond the family: the same controllers where the paper did not look
#
# Every case above comes from one narrow family: the goal at (3, 3) straight ahead, three obstacles
# crossing the corridor.  Coursework does not stay there.  The **broad** family
# (`scenarios.sample_broad`, its own seed ranges `broad-train`, `broad-val`, `broad-eval`) puts the
# goal in any direction at 1.5-5 m, with 1-6 obstacles of radius 0.15-0.4 m, about a third of them
# static, and starts at rest or moving in any heading.  A few of its evaluation cases:

# %%
from pierflow.env import scenarios
from pierflow.eval import generalisation as gen
from pierflow.viz import generalisation as viz_gen
from pierflow.viz.env import draw_scenario_grid

draw_scenario_grid(scenarios.suite("broad-eval", 6), cols=6, size=2.6);

# %% [markdown]
# A policy that imitates an expert learns the expert's actions on the states the expert visited.
# Off those states it has no teacher: this is *distribution shift*, the classic limit of imitation
# learning.  The observation helps (it is body-frame, goal-relative and keeps the $K = 3$ nearest
# threats, so a goal "to the left" is a goal to the left wherever the robot stands), but in the paper's
# family every goal lies dead ahead, so "to the left" was never in the data.
#
# `python -m pierflow reproduce --profile broad` (`data/results/reproduce_broad.json`) collects 4000
# expert rollouts on `broad-train`, puts the paper's own 2000 beside them, trains PIER-Flow and BC-MLP
# on the union with the shipped recipe (checkpoints chosen on `broad-val`), and runs every
# controller on 1000 cases of each family:
# `data/results/generalisation.json`.  The two new policies are `load_controller("pierflow-broad")`
# and `load_controller("bc-broad")`; their weights are stored in int8, one scale per row
# (`pierflow.policies.storage`), to keep the repository small.

# %%
from pierflow.io import read_json

gen_table = read_json(gen.SHIPPED, "generalisation results") if gen.SHIPPED.exists() else None
if gen_table is None:
    print(f"{gen.SHIPPED} is missing: python -m pierflow reproduce --profile broad --ship makes it")
else:
    display(Markdown(viz_gen.markdown_table(gen_table)))

# %% [markdown]
# Where do the failures sit?  The broad cases split by obstacle count, by start-goal distance and by
# the goal's bearing off the robot's heading at the start (the paper's family is all in the first
# bin, 0-45 degrees).

# %%
if gen_table is not None:
    display(Markdown(viz_gen.breakdown_markdown(gen_table, "broad", "by_bearing")))
    viz_gen.figure(gen_table);

# %% [markdown]
# In the shipped table the expert is flat across the bins (94-96 % in every bearing bin), while the
# PIER-Flow of the paper's family falls with the bearing: 77 % of the cases whose goal lies within 45
# degrees of its heading, 22 % of those behind it (135-180 degrees), mostly by collisions.  Its
# observation has the goal in the body frame, and in its training data that vector always pointed
# straight ahead: it never learned what to do with a goal to the side.  More obstacles hurt too (72 %
# with one, 27 % with six), partly for the same reason: it has to steer around more of them off its
# one learned direction.  The filter turns most of those collisions into timeouts (the robot is
# kept safe, not taken to its goal), but not all: some broad episodes still collide behind it.  The
# next cell replays them and prints when each is hit and how fast the robot is moving then.  That
# filter keeps the settings chosen on the paper's family (margin 0.05 m, alpha 8 /s).  Trained on
# the broad family, the same recipe closes most of the gap: compare the rows "(broad)" above.
# Their filter has settings of its own, chosen on broad-val (margin 0.02 m, alpha 1 /s,
# `shield.BROAD`): no setting there was both free of collisions and as successful as the bare
# policy, so the rule took the one without collisions, a filter that keeps away early and trades
# collisions for timeouts.  Chosen again for the broad PIER-Flow's own selector (below), the same
# rule took margin 0 m, alpha 1 /s (`shield.BROAD_FLOW`; "The safety filter's settings for the
# shipped broad selector").

# %%
if gen_table is not None:
    hit = gen.failed_cases(gen_table, "broad", "pierflow-shielded", "collision")[:book.scale(20, 2)]
    cases_h, res_h = bench.rerun([{"scenario": s} for s in hit], "pierflow-shielded")
    for case, res in zip(cases_h, res_h):
        step = np.diff(np.asarray(res.trajectory)[-2:, :2], axis=0)
        print(f"{case.id}: {res.outcome} at {res.time_s:.2f} s, moving at {np.linalg.norm(step) / 0.05:.2f} m/s, "
              f"{len(case.obstacles)} obstacles")

# %% [markdown]
# The paper-family PIER-Flow's collisions on broad cases, replayed alone, then the same cases under
# the policy trained on the broad family.

# %%
if gen_table is not None:
    sids = gen.failed_cases(gen_table, "broad", "pierflow", "collision")[:book.scale(6, 2)]
    cases_b, res_b = bench.rerun([{"scenario": s} for s in sids], "pierflow")
    viz_bench.draw_failures(cases_b, "pierflow", res_b);
    if "pierflow-broad" in bench.available(["pierflow-broad"]):
        _, res_bb = bench.rerun([{"scenario": s} for s in sids], "pierflow-broad")
        print("PIER-Flow (broad) on the same cases:", [r.outcome for r in res_bb])
        viz_bench.draw_failures(cases_b, "pierflow-broad", res_bb);

# %% [markdown]
# ### The expert's corrections: DAgger
#
# More expert episodes help (the record of trials, "More broad data"), but they show the policy only
# the states the *expert* visits.  DAgger (Ross, Gordon and Bagnell, 2011) asks the expert about the
# states the *policy* visits: the policy drives, and at every step the MPC plans from where the
# policy has taken the robot; that plan is the label.  `dagger.Relabel` is such a driver: it executes
# the policy's chunks exactly as the benchmark does and carries the expert's chunk beside them.  Here
# the paper-family PIER-Flow drives a broad *training* case, and the curve is how far the expert's
# command lies from the one the policy sent.

# %%
from pierflow.env.sim import run_episode
from pierflow.eval import dagger
from pierflow.expert.mpc import make_controller as make_mpc
from pierflow.registry import load_controller

paper_flow = load_controller("pierflow")
case = next(sc for sc in scenarios.suite("broad-train", 40) if run_episode(sc, paper_flow).outcome == "collision")
driven, labels = dagger.relabelled_episode(case, paper_flow, make_mpc())
viz_gen.draw_corrections(case, driven, labels);

# %% [markdown]
# Those labels are training data that no expert episode contains: the moments just before a
# collision, and what to do there.  `python -m pierflow dagger --driver CHECKPOINT` collects them (every
# driven episode is kept, whatever its outcome), `python -m pierflow merge` joins them to the expert's
# episodes, and `reproduce --profile broad --set rollouts=2000 --set paper_rollouts=0 --set dagger=2000`
# runs one round end to end: the PIER-Flow of the 2000 expert episodes drives 2000 more, and both
# policies are trained again on the union.
# Run once with its rule fixed beforehand (the record of trials, "The expert's corrections on the
# policy's own states: DAgger"), one round did not beat twice the expert's own data: on broad-val
# 500..1499 it reached 936 successes and 31 collisions in float32 against 943 and 29, and stored in
# int8 it fell to 573 successes.  The relabelled states carry the driver's own yaw rates, which the
# expert never produces, and the normaliser scales those up.  What the policy visits changes the
# data in ways the expert's own episodes never did.  A second round started from the shipped
# `pierflow-broad` and drove as it does (`--set dagger=2000 --set std_floor=0.05`). It kept those
# narrow features at unit scale (`train --std-floor`), so int8 no longer broke it. On broad-val
# 32000..35999 it still collided as often as the model it started from (47 against 48 of 4000) and
# timed out more, on both families ("DAgger with a std floor" in the record).
#
# The broad policy also loses a little on the paper's own cases, whose kind is rare in the broad
# data.  The first broad policies learned from 2000 broad rollouts alone; `reproduce --profile broad
# --set rollouts=2000 --set paper_rollouts=0` trains them again.  The paper's 2000 expert rollouts
# beside the broad ones (`merge --mixed`), the union trained on once under its rule (the record,
# "The paper's episodes beside the broad ones"), did better on broad-val (941 successes and 34
# collisions against the 2000-rollout model's 926 and 46) but stayed 16 successes
# below the paper-family PIER-Flow on the paper's val cases (974 against 990), mostly by timeouts:
# more data of the right kind helps the broad family, yet the one network is slower on the narrow one.
# With 4000 broad rollouts beside the paper's 2000 ("Both kinds of data at scale") it came closest
# yet on broad-val with the paper's two candidates, 953 successes and 18 collisions against the expert's 965 and 9, and still 15
# successes short on the paper's val cases.  Twice that again (8000 and 4000), with the
# checkpoint chosen on the val cases of both families, kept the paper's family (977 against the
# paper-family PIER-Flow's 983) but chose an early epoch that had not yet learned the broad one
# (938 successes, 28 collisions): "At scale, selected on both families" in the record.  Chosen on
# broad-val alone, the same run kept a later epoch and still did no better than half its data:
# 947 successes and 23 collisions, the paper's cases kept (975).  The collisions fell from 46 to
# about 20 as the data grew four-fold and then stopped falling; every one is a graze of at most
# 2.4 cm, most in scenes of five or six obstacles ("At scale, selected on the broad family").
#
# One lever did move them without new data: the candidates.  Chapter 06 shows that one Euler step
# sends every latent of the bank to the conditional mean, so on the paper's family eight candidates
# choose no better than two.  The broad policy's one-step candidates are not all one, and the
# selector of Eq. (10) can use the difference: on broad-val 1500..3499, eight candidates instead of
# two gave 1844 successes and 81 collisions against 1823 and 112 (sixteen did no better), so
# `pierflow-broad` drew eight ("How many candidates the broad policy draws" in the record).  The
# paper family's PIER-Flow keeps the paper's two.  With eight different candidates the selector does
# choose, yet a wider margin in its obstacle term (0.3-0.6 m against d_safe's 0.2 m) moved the
# collisions by four at most ("The broad selector's margin").  Scoring 5 commands of each candidate
# (0.25 s) instead of the 2 that run gave 1850 successes and 79 collisions against 1840 and 86 on
# broad-val 5500..7499, so `pierflow-broad` scores `CHECKED_BROAD = 5` ("How far ahead the broad
# selector looks"); the whole chunk, 20 commands, did worse (1838 and 99).
#
# The largest step came from the bank itself.  Its rows are N(0, I), the noise of training, and one
# Euler step brings them close together, while the collisions are grazes of a few centimetres.
# Drawn twice as wide (`latent_scale = 2`, the first row still the noise mean), the bank gave 1875
# successes and 36 collisions against 1855 and 74 on broad-val 7500..9499, and no fewer successes on
# the paper's val cases (1955 against 1953); three times as wide cost 133 successes, by timeouts
# ("How wide the broad policy's latent bank is").  `pierflow-broad` draws from a bank of std
# `LATENT_SCALE_BROAD = 2`.  From it, 24 candidates gave 1876 successes and 26 collisions against
# eight's 1869 and 32 on broad-val 9500..11499 ("How many candidates, from the wider bank"):
# `M_BROAD = 24`.  With more candidates, the selector more often finds several that cost nothing;
# giving such a tie to the one nearest the noise mean's chunk instead of the lowest index
# (`tie = "nearest"`, `TIE_BROAD`) removed timeouts on both families: 1879 and 1948 successes
# against 1868 and 1942 on broad-val and the paper's val cases ("Which candidate a tie goes to").
#
# Those four settings were chosen on the 2000-rollout model.  The 4000 + 2000 model that had missed
# its rule at the paper's selector was then judged with them, on val cases no trial had used
# ("The half-scale data with the shipped selector"): 1877 successes and 22 collisions against the
# 2000-rollout model's 1864 and 31 on broad-val 22000..23999, and 1964 against 1962 on the paper's
# val cases.  It was shipped first, trained under the recipe's early stop, which ended at epoch 40
# with its closed loop flat.  Run to its 100 epochs, the same recipe kept epoch 60 ("The broad recipe
# without its early stop"). That model had 13 successes more on the paper's val cases, but 2 more
# broad-val collisions than the shipped model, so it was not taken. Judged again against the
# expert's collisions, on val cases no trial had used ("The model without the early stop, judged
# against the expert"), it had 1967 successes against 1952 on the paper's cases, and on broad-val
# 1892 successes and 23 collisions against the expert's 1905 and 25. It is the shipped
# `pierflow-broad`, with all four settings in the table above, and `reproduce --profile broad`
# runs the recipe to its end.
#
# Its selector scores the K = 3 threats that S_t encodes, as the paper family's does. Scoring every
# perceived obstacle instead (`perceive="all"`, an option of `PierFlowController`) changed 29 of
# 4000 broad-val episodes, in both directions, and the collisions by one: 43 against 44 ("Every
# perceived obstacle in the broad selector"). The broad policy's collisions do not come from
# obstacles its selector cannot see.
#
# How close it is to its expert depends on how many cases decide it. On the 1000 evaluation cases of
# the table above it has 14 collisions where the expert has 13, one over the target; on 4000
# broad-val cases it has 44 against the expert's 57, and 94.55 % success against 95.08 % ("The
# shipped broad policy against its expert on 4000 val cases"). A count of rare events near 13 has a
# standard deviation of about its square root, 3.6: one episode is well inside it.

# %% [markdown]
# ### Your own scenario
#
# A scenario is a small JSON file (DESIGN.md's format, `scenarios.load` checks every field and names the
# one that is wrong).  Edit this one: put the goal behind the robot, add a static wall of discs, make an
# obstacle chase the robot.  Then run both policies and their expert on it.

# %%
my_case = {"version": 1, "scenarios": [{
    "id": "my-wall",
    "start": {"x": 0.0, "y": 0.0, "theta": 0.0, "vx": 0.0, "vy": 0.0, "omega": 0.0},
    "goal": {"x": -1.0, "y": 3.0, "theta": 0.0},            # behind and to the left of the robot
    "obstacles": [{"x": -0.5 + 0.45 * i, "y": 1.5, "vx": 0.0, "vy": 0.0, "radius": 0.2} for i in range(4)]
                 + [{"x": -2.0, "y": 2.2, "vx": 0.6, "vy": 0.0, "radius": 0.25}],
    "max_time_s": 7.75}]}
from pierflow.config import RESULTS_DIR

path = RESULTS_DIR / "my_scenario.json"          # results/ of the checkout (not committed)
path.parent.mkdir(parents=True, exist_ok=True)
path.write_text(json.dumps(my_case, indent=1))
mine = scenarios.load(path)[0]
runs = gen.run_controllers(mine, ["mpc", "pierflow", "pierflow-broad"])
print({name: (r.outcome, round(r.time_s, 2)) for name, r in runs.items()})
viz_gen.draw_controllers(mine, runs);

# %% [markdown]
# ## Exercises
#
# 1. Rerun the live benchmark with 500 cases.  Which differences between controllers survive the
#    Wilson intervals?
# 2. Make a harder family: edit a copy of `scenarios.sample` to use five obstacles, write 200 cases
#    with `scenarios.save`, and benchmark them with `python -m pierflow bench --scenarios FILE`.
#    Which controller degrades most?  Then run `pierflow-broad` on the same file.
# 3. Draw the broad family's failures of BC-MLP (broad) by obstacle count.  Which of the observation's
#    choices (the $K = 3$ threats, the dummy distance of an absent obstacle) would you change first?
# 4. Run a second DAgger round: let the PIER-Flow of `--set dagger=2000` drive (`python -m pierflow dagger`),
#    merge, train, and compare on `broad-val`.  Does the second round still lower the collisions?
# 5. The latency column is single-query.  Time `controller.plan_batch` on 2000 views at once and
#    compute the *throughput* per decision.  Why is that not the number a robot cares about?
# 6. Replay a CBF timeout and plot its speed over time.  Where does it freeze, and which constraint is
#    active?
# 7. Change `--threads` of `python -m pierflow latency` from 1 to 2 for PIER-Flow and DDPM.  Which one
#    gains, and why?
