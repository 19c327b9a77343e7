"""A small real dashboard database for the viewer's benchmark and tests, and the dashboard over it.

Two runs are written exactly as the server writes them (``server.jobs.sink.DBSink``): a
ground-truth-input run without a decoder, and a perceived-input run with a trained
``perception.pt`` and a fitted ``gp.pt``; each gets episodes of the scripted oracle (with action
noise, so they take a few steps) driven in the real simulator, frames stored for the first, and a
``policy.pt`` written by the loop's own checkpoint code (``april.checkpoint.save_checkpoint``): an A2C of the
run's input size with its input normaliser fitted to the run's inputs, not trained (the viewer's
figures do not depend on what the policy learned; its "ask the policy" panel needs one to act).

:func:`serve_dashboard` runs the real dashboard app (API, web UI, viewer) on a free loopback port in
a thread, so a benchmark or test can also look at the viewer's sessions.
"""

from __future__ import annotations

import logging
from collections.abc import Iterator
from contextlib import contextmanager
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from april.config import EnvConfig, GPConfig, PerceptionConfig, RLInput, RunConfig
from april.envs import make
from april.envs.policies import oracle_action
from april.metrics import EpisodeRecord
from benchmarks.process import ThreadServer, free_port
from server.settings import Settings

log = logging.getLogger(__name__)


def oracle_record(
    env_cfg: EnvConfig,
    seed: int,
    *,
    noise: float = 0.5,
    frames: bool = True,
    phase: str = "eval",
    perception: Any = None,
    oracle_scale: float = 0.5,
) -> EpisodeRecord:
    """One episode of ``oracle_scale`` × the oracle plus Gaussian action noise (0 × the oracle: a
    random walk that runs all T steps), recorded as the core records it."""
    env = make(env_cfg)
    rng = np.random.default_rng(seed)
    obs, info = env.reset(seed=seed)
    states, qpos, imgs = [obs["state"].tolist()], [info["qpos"].tolist()], [obs["image"]]
    actions, rewards = [], []
    done = False
    while not done:
        a = np.clip(oracle_scale * oracle_action(obs["state"]) + noise * rng.standard_normal(3), -1.0, 1.0)
        obs, r, term, trunc, info = env.step(a)
        states.append(obs["state"].tolist())
        qpos.append(info["qpos"].tolist())
        imgs.append(obs["image"])
        actions.append(a.tolist())
        rewards.append(float(r))
        done = term or trunc
    env.close()
    stack = np.stack(imgs)
    return EpisodeRecord(
        phase=phase,
        index=seed,
        length=len(actions),
        success=bool(info["is_success"]),
        goal=[float(v) for v in env.goal],
        states=states,
        actions=actions,
        rewards=rewards,
        qpos=qpos,
        obstacle=info.get("obstacle"),
        perceived=None if perception is None else perception.encode(stack).tolist(),
        frames=stack if frames else None,
    )


def write_policy(cfg: RunConfig, records: list[EpisodeRecord], run_dir: Path) -> Path:
    """``run_dir/policy.pt`` as the training loops write it: an A2C with the run's input size, its
    normaliser fitted to the policy inputs of ``records`` (s̄, or the recorded φ_enc), untrained."""
    from april.a2c import A2C
    from april.checkpoint import save_checkpoint
    from april.variants import input_dim

    dim = input_dim(cfg)
    inputs = np.concatenate(
        [
            np.asarray(r.states if cfg.input == RLInput.gt else r.perceived, dtype=np.float64)
            if cfg.input != RLInput.gt_perceived
            else np.concatenate([np.asarray(r.states), np.asarray(r.perceived)], axis=1)
            for r in records
        ]
    )
    if inputs.shape[1] != dim:
        raise ValueError(f"demo policy: inputs have {inputs.shape[1]} dims, the run's policy takes {dim}")
    agent = A2C(obs_dim=dim, cfg=cfg.a2c, seed=cfg.seed)
    agent.net.set_normalizer(inputs)
    run_dir.mkdir(parents=True, exist_ok=True)
    counts = {"sim_episodes": 0, "sim_steps": 0, "imagined_steps": 0, "renders": 0}
    return save_checkpoint(run_dir, cfg, agent, np.random.default_rng(cfg.seed), 0, counts, 0.0)


@contextmanager
def serve_dashboard(demo: DemoDB, **settings: Any) -> Iterator[Any]:
    """The dashboard app over ``demo`` (API, built web UI when ``web_dist`` is given, the viewer; no
    dispatcher: the demo runs are rows, not jobs) served on a free loopback port in a thread by
    :class:`benchmarks.process.ThreadServer`. Yields the FastAPI app with ``app.url`` set."""
    cfg = Settings(
        **{
            "database_url": demo.database_url,
            "artifacts_dir": demo.artifacts_dir,
            "port": free_port(),
            "viser_port": 0,
            "dispatcher": False,
            **settings,
        }
    )
    with ThreadServer(cfg) as live:
        live.app.url = live.url  # type: ignore[union-attr]
        yield live.app


@dataclass
class DemoDB:
    """Where the demo database lives and what is in it."""

    database_url: str
    artifacts_dir: Path
    gt_run: int
    perceived_run: int
    episodes: dict[int, list[int]]  # run id → episode ids


def build_demo_db(
    root: Path,
    *,
    env: str = "reach_obstacle",
    episodes: int = 2,
    max_steps: int = 50,
    noise: float = 0.5,
    perception_cfg: PerceptionConfig | None = None,
    seed: int = 0,
    oracle_scale: float = 0.5,
) -> DemoDB:
    """Write the two runs of the module doc into ``root/experiments.db`` and ``root/artifacts``."""
    from april.envs.dataset import collect_random
    from april.gp import GPDynamics
    from april.perception import train_perception
    from server.jobs.sink import DBSink
    from server.models import Episode
    from server.store import crud
    from server.store.db import init_db, make_engine, write_session

    root = Path(root)
    url = f"sqlite:///{root / 'experiments.db'}"
    arts = root / "artifacts"
    engine = make_engine(url)
    init_db(engine)
    env_cfg = EnvConfig(name=env, max_steps=max_steps)
    pcfg = perception_cfg or PerceptionConfig(n=8, m=6, channels=(8, 16, 16), epochs=2, batch_size=32)
    cfgs = {
        "gt": RunConfig(name="gt-input", input=RLInput.gt, env=env_cfg, seed=seed),
        "perceived": RunConfig(
            name="perceived", input=RLInput.perceived, env=env_cfg, perception=pcfg, seed=seed
        ),
    }
    ids: dict[str, int] = {}
    with write_session(engine) as s:
        for key, cfg in cfgs.items():
            ids[key] = int(crud.create_run(s, cfg=cfg).id)
    # the perceived run's decoder and GP, trained on random-policy data as the pipeline does
    data = collect_random(
        env_cfg.model_copy(update={"max_steps": 25}), episodes=2, seed=seed, goal_resamples=1
    )
    frames, states = data.perception_frames()
    run_dir = arts / str(ids["perceived"])
    run_dir.mkdir(parents=True, exist_ok=True)
    perception, _ = train_perception(frames, states, pcfg, seed=seed, out_dir=run_dir)
    p_path = run_dir / "perception.pt"
    if not p_path.exists():
        perception.save(p_path)
    gp = GPDynamics(GPConfig(train_iters=40)).fit(data.states[:, :3], data.actions, data.next_states[:, :3])
    g_path = gp.save(run_dir / "gp.pt")
    out: dict[int, list[int]] = {}
    for key, run_id in ids.items():
        sink = DBSink(engine, run_id, arts / str(run_id), background=False)
        recs = []
        for i in range(episodes):
            rec = oracle_record(
                env_cfg,
                seed=100 + i,
                noise=noise,
                frames=i == 0,
                perception=perception if key == "perceived" else None,
                oracle_scale=oracle_scale,
            )
            sink.episode(rec)
            recs.append(rec)
        if key == "perceived":
            sink.artifact("perception.pt", p_path)
            sink.artifact("gp.pt", g_path)
            if (run_dir / "reconstructions.png").exists():  # train_perception's input | reconstruction grid
                sink.artifact("reconstructions.png", run_dir / "reconstructions.png")
            if perception.n > perception.m:  # what the free dims hold, as a fit writes it (april.probes)
                from april.probes import ARTIFACT_PROBES, write_probes

                sink.artifact(ARTIFACT_PROBES, write_probes(perception, env_cfg, run_dir / ARTIFACT_PROBES))
        sink.artifact("policy.pt", write_policy(cfgs[key], recs, arts / str(run_id)))
        sink.close()
        from server.store.db import read_session

        with read_session(engine) as s:
            out[run_id] = [int(e.id) for e in crud.list_episodes(s, run_id=run_id) if isinstance(e, Episode)]
    engine.dispose()
    return DemoDB(url, arts, ids["gt"], ids["perceived"], out)


def wait_ready(app: Any, count: int = 1, timeout: float = 30.0) -> list[Any]:
    """Block until ``count`` sessions of a :class:`server.viewer.app.ViewerApp` have finished their
    first selection (the app notifies its ``_ready`` condition then); the ready sessions (tests, bench)."""
    with app._ready:
        ok = app._ready.wait_for(lambda: sum(getattr(s, "ready", False) for s in app.sessions.values()) >= count,
                                 timeout)  # fmt: skip
    ready = [s for s in app.sessions.values() if getattr(s, "ready", False)]
    if not ok:
        raise TimeoutError(f"viewer: {len(ready)} of {count} clients ready after {timeout:.0f}s")
    return ready
