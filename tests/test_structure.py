"""The code's shape: no import circles, the scene registered on import, CLI defaults read from the configs,
older records filled in by one migrate()."""

from __future__ import annotations

import subprocess
import sys

import click
import typer

from rlihf_cli import provenance


def _modules() -> list[str]:
    root = provenance.SOURCE_ROOT
    names = []
    for path in sorted(root.rglob("*.py")):
        parts = path.relative_to(root).with_suffix("").parts
        names.append(".".join(parts[:-1]) if parts[-1] == "__init__" else ".".join(parts))
    return [n for n in names if n]


def test_no_rlihf_module_imports_itself_through_others():
    """Also imports inside functions and under TYPE_CHECKING count: each is a dependency."""
    graph = {m: provenance.imports_of(m) - {m} for m in _modules()}
    package_inits = {m for m in graph if provenance.module_path(m).name == "__init__.py"}
    state: dict[str, int] = {}

    def visit(module: str, trail: list[str]) -> None:
        state[module] = 1
        for dependency in sorted(graph.get(module, ())):
            if dependency in package_inits:  # `from rlihf_cli.sim import x` names the package, not a cycle
                continue
            if state.get(dependency) == 1:
                raise AssertionError("import circle: " + " -> ".join(trail[trail.index(dependency):] + [dependency]))
            if dependency not in state:
                visit(dependency, trail + [dependency])
        state[module] = 2

    for module in graph:
        if module not in state:
            visit(module, [module])


def test_import_then_gym_make_in_a_fresh_interpreter():
    code = ("import rlihf_cli, gymnasium as gym\n"
            "env = gym.make('rlihf/ClutteredPickPlace-v0')\n"
            "obs, _ = env.reset(seed=0)\n"
            "print(obs.shape[0], env.spec.max_episode_steps, type(env.unwrapped).__name__)\n")
    done = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=120)
    assert done.returncode == 0, done.stderr[-2000:]
    assert done.stdout.split() == ["86", "1000", "ClutteredPickPlaceEnv"]


def test_cli_defaults_are_the_configs_defaults():
    from rlihf_cli.cli import app
    from rlihf_cli.eeg.decoder_config import DecoderConfig
    from rlihf_cli.eeg.preprocess_config import PreprocessConfig
    from rlihf_cli.rl.evaluate_config import EvaluationConfig
    from rlihf_cli.rl.sac_settings import SACSettings
    from rlihf_cli.rl.train_config import TrainConfig
    from rlihf_cli.sim.scene import SceneConfig

    group = typer.main.get_command(app)
    ctx = click.Context(group)

    def defaults(command: str) -> dict:
        return {p.name: p.default for p in group.get_command(ctx, command).params}

    train, decoder = defaults("train"), defaults("pretrain-decoder")
    sac, config, scene = SACSettings(), TrainConfig(reward="dense"), SceneConfig()
    assert (train["steps"], train["eval_every"], train["seed"], train["w_hf"]) == (config.steps, config.eval_every, config.seed, config.w_hf)
    assert (train["lr"], train["batch_size"], train["gamma"], train["tau"]) == (sac.learning_rate, sac.batch_size, sac.gamma, sac.tau)
    assert (train["demos"], train["expert_starts"], train["ent_coef"]) == (sac.demos, sac.expert_starts, sac.ent_coef)
    assert tuple(int(x) for x in train["net_arch"].split(",")) == sac.net_arch
    assert (train["horizon"], train["action"]) == (scene.horizon, scene.action)
    assert (decoder["f1"], decoder["d"], decoder["f2"], decoder["max_epochs"], decoder["batch_size"]) == (8, 2, 16, DecoderConfig().max_epochs, DecoderConfig().batch_size)
    preprocess = defaults("preprocess")
    assert (preprocess["l_freq"], preprocess["h_freq"], preprocess["sfreq"]) == (PreprocessConfig().l_freq, PreprocessConfig().h_freq, PreprocessConfig().sfreq)
    assert defaults("evaluate")["rollouts"] == EvaluationConfig().rollouts


def test_migrate_fills_older_records_with_what_they_were_made_with():
    from rlihf_cli.migrate import migrate_training
    from rlihf_cli.sim.env import TaskConfig
    from rlihf_cli.sim.observer import ObserverConfig

    today = TaskConfig().to_dict()
    old_task = {**today, "scene": {k: v for k, v in today["scene"].items() if k != "impratio"},
                "rewards": {k: v for k, v in today["rewards"].items() if k not in ("reach_scales", "lift_share")}}
    old = {"reward": "dense", "sac": {"batch_size": 256}, "task": old_task, "observer": {"margin": 0.05}}
    filled = migrate_training(old)
    assert filled["sac"] == {"batch_size": 256, "demos": 0, "expert_starts": 0.0}
    assert filled["task"]["scene"]["impratio"] == 20.0 and filled["task"]["rewards"]["reach_scales"] == (2.0,)
    assert filled["task"]["rewards"]["lift_share"] is None and filled["observer"]["min_advance"] is None
    task = TaskConfig.from_dict(old_task)
    assert task.scene.impratio == 20.0 and task.rewards.reach_scales == (2.0,)
    assert ObserverConfig(**filled["observer"]).min_advance is None  # the old observer had no stall rule
    assert migrate_training(migrate_training(old)) == filled  # a full record is left as it is
