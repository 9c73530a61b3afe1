"""A sweep protocol: which decoder, conditions, subjects, seeds, budget and evaluation to run.

A protocol is a TOML file (the built-in presets ``thesis``, ``lite`` and ``smoke`` are such
files, in ``presets/``)::

    name = "lite"                     # required: names the protocol in tables and --out
    description = "..."               # optional
    seeds = [0, 1, 2]                 # required, at least one

    [subjects]                        # required when a condition is rlihf
    select = "decoder-accuracy"       # "all", "listed" (with ids) or "decoder-accuracy" (with ranks)
    ids = ["1", "5"]                  # with select = "listed"
    ranks = ["best", "median", "worst"]  # with select = "decoder-accuracy": by held-out balanced accuracy

    [decoder]                         # optional: `rlihf pretrain-decoder` settings (DecoderConfig fields)
    max_epochs = 30

    [budget]                          # required
    steps = 150000
    eval_every = 10000

    [expert]                          # optional: the scripted expert's help, the same for every condition
    demos = 20
    expert_starts = 0.5

    [train]                           # optional: `rlihf train` settings (SACSettings fields, the task, feedback)
    feedback = "streaming"            # or "lookup" (identical rewards, faster)
    horizon = 1000
    net_arch = [256, 256]

    [[conditions]]                    # required, one table per condition
    reward = "sparse"
    [[conditions]]
    reward = "dense"
    shaping = ["reach_weight=0.1"]    # optional, dense only (`rlihf train --shaping`)
    [[conditions]]
    reward = "rlihf"
    w_hf = [0.1, 0.4, 0.7]            # one condition per weight, each in [0, 10]
    schedule = "constant"             # or "linear", with w_hf_end

    [evaluation]                      # optional: `rlihf evaluate` settings
    rollouts = 5
    seed_base = 1000000
    references = ["expert", "random"]

Fields left out keep the defaults of the stage commands, so a protocol names only what it
changes. Every error names the file and the field.
"""

from __future__ import annotations

import tomllib
import typing
from dataclasses import dataclass, fields
from importlib import resources
from pathlib import Path
from typing import Any

from rlihf_cli.eeg.decoder_config import DecoderConfig
from rlihf_cli.errors import BadInput
from rlihf_cli.rl.evaluate import REFERENCE_POLICIES
from rlihf_cli.rl.evaluate_config import EvaluationConfig
from rlihf_cli.rl.feedback import FEEDBACK_MODES, SCHEDULES
from rlihf_cli.rl.reward import TRAINING_REWARDS
from rlihf_cli.rl.sac_settings import SACSettings
from rlihf_cli.rl.train_config import TrainConfig
from rlihf_cli.sim.env import TaskConfig
from rlihf_cli.sim.rewards import RewardConfig, with_shaping
from rlihf_cli.sim.scene import ACTION_MODES, SceneConfig

PRESETS = ("thesis", "lite", "smoke")
SUBJECT_SELECTIONS = ("all", "listed", "decoder-accuracy")
RANKS = ("best", "median", "worst")
DECODER_FIELDS = tuple(f.name for f in fields(DecoderConfig) if f.name != "subjects")
"""Every decoder setting but ``subjects``: the sweep trains every fold, so that each subject has
its held-out decoder and the accuracy ranking spans the whole cohort."""
SAC_FIELDS = tuple(f.name for f in fields(SACSettings) if f.name not in ("demos", "expert_starts"))
TRAIN_FIELDS = (*SAC_FIELDS, "action", "horizon", "feedback")


@dataclass(frozen=True)
class Condition:
    """One training condition: a reward and, for rlihf, one feedback weight (and its schedule)."""

    reward: str
    w_hf: float | None = None
    schedule: str = "constant"
    w_hf_end: float | None = None
    shaping: tuple[str, ...] = ()

    @property
    def name(self) -> str:
        if self.reward != "rlihf":
            return self.reward + (" (" + ", ".join(self.shaping) + ")" if self.shaping else "")
        if self.schedule == "linear":
            return f"rlihf w_hf={self.w_hf:g}->{self.w_hf_end:g}"
        return f"rlihf w_hf={self.w_hf:g}"


@dataclass(frozen=True)
class Subjects:
    """Whose EEG the rlihf conditions use."""

    select: str
    ids: tuple[str, ...] = ()
    ranks: tuple[str, ...] = ()


@dataclass(frozen=True)
class Protocol:
    name: str
    source: str
    """Where it came from, for messages: ``preset 'lite'`` or the file's path."""
    description: str
    seeds: tuple[int, ...]
    conditions: tuple[Condition, ...]
    subjects: Subjects | None
    decoder: DecoderConfig
    steps: int
    eval_every: int
    sac: SACSettings
    scene: SceneConfig
    feedback: str
    evaluation: EvaluationConfig
    references: tuple[str, ...]

    @property
    def needs_decoder(self) -> bool:
        return any(c.reward == "rlihf" for c in self.conditions)

    def train_config(self, condition: Condition, subject: str | None, seed: int) -> TrainConfig:
        """The run's TrainConfig, built as `rlihf train` builds it from the same settings."""
        rewards = with_shaping(RewardConfig(), list(condition.shaping))
        rlihf = {"w_hf": condition.w_hf, "w_hf_schedule": condition.schedule, "w_hf_end": condition.w_hf_end} if condition.reward == "rlihf" else {}
        return TrainConfig(
            reward=condition.reward, subject=subject, seed=seed, steps=self.steps, eval_every=self.eval_every, sac=self.sac,
            task=TaskConfig(scene=self.scene, rewards=rewards), **rlihf,
        )

    @property
    def reference_task(self) -> TaskConfig:
        """The task the reference policies are evaluated in: the runs' scene, no shaping."""
        return TaskConfig(scene=self.scene)


def load_preset(name: str) -> Protocol:
    if name not in PRESETS:
        raise BadInput(f"--preset must be one of {', '.join(PRESETS)}, not {name!r}.")
    text = resources.files("rlihf_cli.sweep").joinpath("presets", f"{name}.toml").read_text()
    return parse(text, f"preset '{name}'")


def load_file(path: Path) -> Protocol:
    if not path.is_file():
        raise BadInput(f"--protocol {path}: there is no such file.")
    try:
        text = path.read_text()
    except (OSError, UnicodeDecodeError) as error:
        raise BadInput(f"--protocol {path} cannot be read as text ({error}).") from None
    return parse(text, str(path))


def parse(text: str, source: str) -> Protocol:
    """Read and check a protocol; every problem raises BadInput naming ``source`` and the field."""
    try:
        data = tomllib.loads(text)
    except tomllib.TOMLDecodeError as error:
        raise BadInput(f"protocol {source} is not valid TOML: {error}.") from None
    return _Reader(source).protocol(data)


# -- reading and checking ----------------------------------------------------------------------

_REQUIRED = object()
_KINDS = {  # name: (test, what the message says)
    "str": (lambda v: isinstance(v, str), "a string"),
    "int": (lambda v: isinstance(v, int) and not isinstance(v, bool), "an integer"),
    "number": (lambda v: isinstance(v, (int, float)) and not isinstance(v, bool), "a number"),
    "bool": (lambda v: isinstance(v, bool), "true or false"),
    "table": (lambda v: isinstance(v, dict), "a table"),
    "tables": (lambda v: isinstance(v, list) and all(isinstance(x, dict) for x in v), "an array of tables ([[...]])"),
}
for _name in ("str", "int", "number"):
    _test, _what = _KINDS[_name]
    _KINDS[f"{_name} list"] = ((lambda test: lambda v: isinstance(v, list) and all(map(test, v)))(_test), f"a list of {_what.split(' ', 1)[1]}s")


class _Reader:
    def __init__(self, source: str):
        self.source = source

    def fail(self, message: str) -> BadInput:
        return BadInput(f"protocol {self.source}: {message}")

    def take(self, table: dict, where: str, name: str, kind: str, default: Any = _REQUIRED) -> Any:
        """``table[name]`` checked against ``kind``; ``default`` if absent (required if none given)."""
        path = f"{where}.{name}" if where else name
        if name not in table:
            if default is _REQUIRED:
                raise self.fail(f"field '{path}' is missing.")
            return default
        value = table.pop(name)
        test, what = _KINDS[kind]
        if not test(value):
            raise self.fail(f"field '{path}' must be {what}, not {value!r}.")
        if kind == "number":
            value = float(value)
        elif kind == "number list":
            value = [float(v) for v in value]
        return value

    def finish(self, table: dict, where: str, known: tuple[str, ...]) -> None:
        """Refuse fields nobody read (a typo would otherwise be ignored silently)."""
        if table:
            name = sorted(table)[0]
            path = f"{where}.{name}" if where else name
            raise self.fail(f"unknown field '{path}'; the fields there are {', '.join(known)}.")

    def choice(self, value: str, allowed: tuple[str, ...], path: str) -> str:
        if value not in allowed:
            raise self.fail(f"field '{path}' must be one of {', '.join(allowed)}, not {value!r}.")
        return value

    def protocol(self, data: dict) -> Protocol:
        top = ("name", "description", "seeds", "subjects", "decoder", "budget", "expert", "train", "conditions", "evaluation")
        name = self.take(data, "", "name", "str")
        if not name.strip() or "/" in name:
            raise self.fail(f"field 'name' must be a non-empty name without '/', not {name!r}.")
        description = self.take(data, "", "description", "str", "")
        seeds = self.seeds(self.take(data, "", "seeds", "int list"))
        conditions = self.conditions(self.take(data, "", "conditions", "tables"))
        subjects_table = self.take(data, "", "subjects", "table", None)
        if subjects_table is None and any(c.reward == "rlihf" for c in conditions):
            raise self.fail("field 'subjects' is missing: the rlihf conditions need to know whose EEG gives the feedback.")
        subjects = self.subjects(subjects_table) if subjects_table is not None else None
        decoder = self.decoder(self.take(data, "", "decoder", "table", {}))
        budget = self.take(data, "", "budget", "table")
        steps = self.take(budget, "budget", "steps", "int")
        eval_every = self.take(budget, "budget", "eval_every", "int")
        self.finish(budget, "budget", ("steps", "eval_every"))
        if steps < 1 or eval_every < 1 or eval_every > steps:
            raise self.fail(f"fields 'budget.steps' ({steps}) and 'budget.eval_every' ({eval_every}) must be at least 1, with eval_every at most steps.")
        expert = self.take(data, "", "expert", "table", {})
        demos = self.take(expert, "expert", "demos", "int", 0)
        expert_starts = self.take(expert, "expert", "expert_starts", "number", 0.0)
        self.finish(expert, "expert", ("demos", "expert_starts"))
        if demos < 0:
            raise self.fail(f"field 'expert.demos' must be 0 or more episodes, not {demos}.")
        if not 0.0 <= expert_starts <= 1.0:
            raise self.fail(f"field 'expert.expert_starts' must be a share in [0, 1], not {expert_starts:g}.")
        sac, scene, feedback = self.train(self.take(data, "", "train", "table", {}), demos, expert_starts)
        evaluation, references = self.evaluation(self.take(data, "", "evaluation", "table", {}))
        self.finish(data, "", top)
        protocol = Protocol(
            name=name, source=self.source, description=description, seeds=seeds, conditions=conditions, subjects=subjects,
            decoder=decoder, steps=steps, eval_every=eval_every, sac=sac, scene=scene, feedback=feedback,
            evaluation=evaluation, references=references,
        )
        for condition in conditions:  # the stage's own checks, on what the protocol makes of it
            try:
                protocol.train_config(condition, "subject" if condition.reward == "rlihf" else None, seeds[0]).check()
            except (BadInput, ValueError) as error:
                raise self.fail(f"condition {condition.name}: {error}") from None
        return protocol

    def seeds(self, seeds: list[int]) -> tuple[int, ...]:
        if not seeds:
            raise self.fail("field 'seeds' is an empty list; give at least one seed.")
        if any(s < 0 for s in seeds) or len(set(seeds)) != len(seeds):
            raise self.fail(f"field 'seeds' must list distinct seeds of 0 or more, not {seeds}.")
        return tuple(seeds)

    def conditions(self, tables: list[dict]) -> tuple[Condition, ...]:
        if not tables:
            raise self.fail("field 'conditions' is empty; give at least one [[conditions]] table.")
        out: list[Condition] = []
        for i, table in enumerate(tables):
            where = f"conditions[{i}]"
            reward = self.choice(self.take(table, where, "reward", "str"), TRAINING_REWARDS, f"{where}.reward")
            shaping = tuple(self.take(table, where, "shaping", "str list", []))
            if shaping and reward != "dense":
                raise self.fail(f"field '{where}.shaping' sets the dense reward's shaping and does not apply to reward {reward!r}.")
            try:
                with_shaping(RewardConfig(), list(shaping))
            except ValueError as error:
                raise self.fail(f"field '{where}.shaping': {error}") from None
            if reward != "rlihf":
                for name in ("w_hf", "schedule", "w_hf_end"):
                    if name in table:
                        raise self.fail(f"field '{where}.{name}' only applies to reward 'rlihf', not {reward!r}.")
                self.finish(table, where, ("reward", "shaping"))
                out.append(Condition(reward, shaping=shaping))
                continue
            weights = self.take(table, where, "w_hf", "number list")
            schedule = self.choice(self.take(table, where, "schedule", "str", "constant"), SCHEDULES, f"{where}.schedule")
            w_hf_end = self.take(table, where, "w_hf_end", "number", None)
            self.finish(table, where, ("reward", "w_hf", "schedule", "w_hf_end"))
            if not weights:
                raise self.fail(f"field '{where}.w_hf' is an empty list; give at least one feedback weight.")
            for w in [*weights, *([w_hf_end] if w_hf_end is not None else [])]:
                if not 0.0 <= w <= 10.0:
                    raise self.fail(f"field '{where}.w_hf' weights must lie in [0, 10], not {w:g}.")
            if schedule == "linear" and w_hf_end is None:
                raise self.fail(f"field '{where}.w_hf_end' is missing: schedule 'linear' ramps w_hf to it.")
            if schedule == "constant" and w_hf_end is not None:
                raise self.fail(f"field '{where}.w_hf_end' only applies to schedule 'linear'.")
            out += [Condition("rlihf", w, schedule, w_hf_end) for w in weights]
        names = [c.name for c in out]
        duplicate = next((n for n in names if names.count(n) > 1), None)
        if duplicate:
            raise self.fail(f"condition {duplicate} is listed twice in 'conditions'.")
        return tuple(out)

    def subjects(self, table: dict) -> Subjects:
        select = self.choice(self.take(table, "subjects", "select", "str"), SUBJECT_SELECTIONS, "subjects.select")
        ids = table.pop("ids", None)
        if ids is not None and not (isinstance(ids, list) and all(isinstance(x, (str, int)) and not isinstance(x, bool) for x in ids)):
            raise self.fail(f"field 'subjects.ids' must be a list of subject ids (strings or integers), not {ids!r}.")
        ranks = self.take(table, "subjects", "ranks", "str list", None)
        self.finish(table, "subjects", ("select", "ids", "ranks"))
        if select == "listed":
            if not ids:
                raise self.fail("field 'subjects.ids' is missing or empty: select 'listed' needs the subjects' ids.")
            ids_text = tuple(str(x) for x in ids)
            if len(set(ids_text)) != len(ids_text):
                raise self.fail(f"field 'subjects.ids' lists a subject twice: {list(ids_text)}.")
            return Subjects("listed", ids=ids_text)
        if ids is not None:
            raise self.fail(f"field 'subjects.ids' only applies to select 'listed', not {select!r}.")
        if select == "decoder-accuracy":
            if not ranks:
                raise self.fail(f"field 'subjects.ranks' is missing or empty: select 'decoder-accuracy' needs some of {', '.join(RANKS)}.")
            for rank in ranks:
                self.choice(rank, RANKS, "subjects.ranks")
            return Subjects("decoder-accuracy", ranks=tuple(dict.fromkeys(ranks)))
        if ranks is not None:
            raise self.fail(f"field 'subjects.ranks' only applies to select 'decoder-accuracy', not {select!r}.")
        return Subjects("all")

    def decoder(self, table: dict) -> DecoderConfig:
        hints = typing.get_type_hints(DecoderConfig)
        values = {}
        for name in DECODER_FIELDS:
            kind = "int" if hints[name] in (int, int | None) else "number"
            value = self.take(table, "decoder", name, kind, None)
            if value is not None:
                values[name] = value
        self.finish(table, "decoder", DECODER_FIELDS)
        config = DecoderConfig(**values)
        try:
            config.check()
        except BadInput as error:
            raise self.fail(f"[decoder]: {error}") from None
        return config

    def train(self, table: dict, demos: int, expert_starts: float) -> tuple[SACSettings, SceneConfig, str]:
        hints = typing.get_type_hints(SACSettings)
        values: dict[str, Any] = {}
        for name in SAC_FIELDS:
            hint = hints[name]
            kind = {float: "number", str: "str", tuple[int, ...]: "int list"}.get(hint, "int")
            value = self.take(table, "train", name, kind, None)
            if value is not None:
                values[name] = tuple(value) if kind == "int list" else value
        if any(n < 1 for n in values.get("net_arch", (1,))) or not values.get("net_arch", (1,)):
            raise self.fail(f"field 'train.net_arch' must list layer sizes of at least 1, not {list(values['net_arch'])}.")
        for name in ("buffer_size", "batch_size", "train_freq", "gradient_steps"):
            if name in values and values[name] < 1:
                raise self.fail(f"field 'train.{name}' must be at least 1, not {values[name]}.")
        if values.get("learning_starts", 0) < 0:
            raise self.fail(f"field 'train.learning_starts' must be 0 or more, not {values['learning_starts']}.")
        action = self.choice(self.take(table, "train", "action", "str", "position"), ACTION_MODES, "train.action")
        horizon = self.take(table, "train", "horizon", "int", SceneConfig().horizon)
        if horizon < 1:
            raise self.fail(f"field 'train.horizon' must be at least 1 control step, not {horizon}.")
        feedback = self.choice(self.take(table, "train", "feedback", "str", "streaming"), FEEDBACK_MODES, "train.feedback")
        self.finish(table, "train", TRAIN_FIELDS)
        return SACSettings(**values, demos=demos, expert_starts=expert_starts), SceneConfig(action=action, horizon=horizon), feedback

    def evaluation(self, table: dict) -> tuple[EvaluationConfig, tuple[str, ...]]:
        defaults = EvaluationConfig()
        rollouts = self.take(table, "evaluation", "rollouts", "int", defaults.rollouts)
        seed_base = self.take(table, "evaluation", "seed_base", "int", defaults.seed_base)
        references = self.take(table, "evaluation", "references", "str list", [])
        self.finish(table, "evaluation", ("rollouts", "seed_base", "references"))
        if rollouts < 1 or seed_base < 0:
            raise self.fail(f"fields 'evaluation.rollouts' ({rollouts}) must be at least 1 and 'evaluation.seed_base' ({seed_base}) 0 or more.")
        for name in references:
            self.choice(name, REFERENCE_POLICIES, "evaluation.references")
        return EvaluationConfig(rollouts=rollouts, seed_base=seed_base), tuple(dict.fromkeys(references))
