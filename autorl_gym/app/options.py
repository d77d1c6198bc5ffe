"""The config's fields as the command line shows them: the options of ``run`` and ``config``, and the reference.

Every config field is an option (``population_size`` -> ``--population-size``), generated from the dataclasses of
:mod:`autorl_gym.config` and the docstring after each field, so the CLI never falls out of step with them. The
options come in the groups of :data:`HELP_GROUPS`; ``--help`` lists the first (:data:`COMMON`) and names the others
(:class:`FoldedHelpCommand`), ``--help-all`` lists every one. :func:`config_reference` is the same fields as the
Markdown table ``docs/configuration.md`` embeds.
"""

from __future__ import annotations

import dataclasses
import json
import re
import typing
from typing import Any

import click
import cloup

from autorl_gym import choices as allowed
from autorl_gym.coercion import did_you_mean
from autorl_gym.config import SECTIONS
from autorl_gym.registry import algorithm_names, registered


def _field_help(klass: type) -> dict[str, str]:
    """Field docstrings (the string literal after each field) from the class source."""
    import ast
    import inspect

    tree = ast.parse(inspect.getsource(klass))
    body = tree.body[0].body  # type: ignore[attr-defined]
    docs = {}
    for node, nxt in zip(body, body[1:]):
        if isinstance(node, ast.AnnAssign) and isinstance(nxt, ast.Expr) and isinstance(nxt.value, ast.Constant):
            docs[node.target.id] = " ".join(str(nxt.value.value).split())  # type: ignore[union-attr]
    return docs


def plain_text(doc: str) -> str:
    """A field docstring for a terminal: reST literals (````x````) and roles (``:mod:`x```) as plain text.

    :param doc: a field docstring.
    """
    return re.sub(r":[a-z]+:`~?([^`]+)`", r"\1", doc).replace("``", "")


def config_fields() -> list[tuple[str, str, Any, Any, str]]:
    """``(section, name, annotation, default, help)`` for every config field."""
    out = []
    for section, klass in SECTIONS.items():
        hints = typing.get_type_hints(klass)
        docs = _field_help(klass)
        for f in dataclasses.fields(klass):
            default = f.default if f.default is not dataclasses.MISSING else f.default_factory()  # type: ignore[misc]
            out.append((section, f.name, hints[f.name], default, docs.get(f.name, "")))
    return out


def _name_choices() -> dict[str, tuple[str, ...]]:
    """The settings that take one of a fixed set of names, and the names (``--help`` lists them)."""
    from agents import CONTROLLERS  # the application layer builds the controllers (runner.py)

    return {
        "algorithm": algorithm_names(),
        "trainer": allowed.TRAINERS,
        "evaluator": allowed.EVALUATORS,
        "executor": allowed.EXECUTORS,
        "reward": allowed.REWARDS,
        "train_frames": allowed.TRAIN_FRAMES,
        "activation": allowed.ACTIVATIONS,
        "init_hyperparameters": allowed.INIT_HYPERPARAMETERS,
        "selection": allowed.SELECTIONS,
        "new_layer_init": allowed.NEW_LAYER_INITS,
        "method": allowed.METHODS,
        "controller": CONTROLLERS,
        "operators": allowed.OPERATORS,
        "verbosity": allowed.VERBOSITIES,
    }


class _NameChoice(click.Choice):
    """One of ``choices``; a bad value is one line naming it, the allowed ones and the closest match (and the new
    name of a renamed value), worded as the config's own check words it."""

    def __init__(self, setting: str, choices: tuple[str, ...]) -> None:
        super().__init__(choices)
        self.setting = setting

    def convert(self, value, param, ctx):
        if value in self.choices:
            return value
        message = allowed.renamed(self.setting, value, self.choices)
        if (self.setting, value) not in allowed.RENAMED_VALUES:
            message += did_you_mean(value, self.choices)
        raise click.UsageError(message, ctx)


class _ListType(click.ParamType):
    """A comma-separated list, e.g. ``400,300``; with ``choices``, each item one of them."""

    name = "LIST"

    def __init__(self, item: type, setting: str = "", choices: tuple[str, ...] | None = None) -> None:
        self.item = item
        self.setting = setting
        self.choices = choices

    def get_metavar(self, param: click.Parameter, ctx: click.Context | None = None) -> str:
        return f"[{'|'.join(self.choices)}],..." if self.choices is not None else self.name

    def convert(self, value, param, ctx):
        if isinstance(value, (list, tuple)):
            items = tuple(value)
        else:
            text = str(value).strip()
            if text in ("", "[]"):
                return ()
            try:
                items = tuple(self.item(v.strip()) for v in text.strip("[]").split(","))
            except ValueError:
                self.fail(f"{value!r} is not a comma-separated list of {self.item.__name__}", param, ctx)
        for item in items:
            if self.choices is not None and item not in self.choices:
                raise click.UsageError(
                    f"invalid {self.setting}={value!r}: {item!r} is not one of {list(self.choices)}"
                    f"{did_you_mean(item, self.choices)}",
                    ctx,
                )
        return items


NONE = "__none__"  # an explicit "none" on the command line, told apart from "option not given"


class _OptionalNumber(click.ParamType):
    """An int or a float (``kind``), or ``none``."""

    def __init__(self, kind: type) -> None:
        self.kind = kind
        self.name = f"{'INT' if kind is int else 'FLOAT'}|none"

    def convert(self, value, param, ctx):
        if str(value).lower() in ("none", "null", NONE):
            return NONE
        try:
            return self.kind(value)
        except ValueError:
            what = "an integer" if self.kind is int else "a number"
            self.fail(f"{value!r} is not {what} or 'none'", param, ctx)


class _OptionalStr(click.ParamType):
    name = "TEXT|none"

    def convert(self, value, param, ctx):
        return NONE if str(value).lower() in ("none", "null", NONE) else str(value)


def _option_for(name: str, hint: Any, default: Any, doc: str, choices: dict[str, tuple[str, ...]]):
    flag = "--" + name.replace("_", "-")
    help_text = f"{plain_text(doc)} [default: {default!r}]"
    origin = typing.get_origin(hint)
    if hint is bool:
        return cloup.option(f"{flag}/--no-{flag[2:]}", name, default=None, help=help_text)
    if origin is tuple:
        kind = _ListType(typing.get_args(hint)[0], name, choices.get(name))
        return cloup.option(flag, name, type=kind, default=None, help=help_text)
    if origin is not None:  # Optional[...]
        inner = [a for a in typing.get_args(hint) if a is not type(None)][0]
        kind = _OptionalNumber(inner) if inner in (int, float) else _OptionalStr()
        return cloup.option(flag, name, type=kind, default=None, help=help_text)
    if name in choices:
        return cloup.option(flag, name, type=_NameChoice(name, choices[name]), default=None, help=help_text)
    kind = {int: click.INT, float: click.FLOAT, str: click.STRING}[hint]
    return cloup.option(flag, name, type=kind, default=None, help=help_text)


COMMON = ("task", "budget", "method", "population_size", "hidden_sizes", "out", "seed", "controller", "device")
"""The settings most runs change: the first group of ``run --help``, the one shown without ``--help-all``."""
METHOD = ("trials", "operators", "controller_path")
"""The method's and the controller's own settings (beside ``method`` and ``controller``, which are common)."""
META_ENV = ("task_pool", "reward", "fitness_history", "argument_actions")
"""What the meta-environment draws its task from, observes, rewards and takes as actions (the controller's view
of a run)."""
EXECUTION = (
    "trainer", "evaluator", "executor", "num_workers", "ray_address", "torch_threads", "cuda_graphs", "tf32",
    "keep_freed_memory",
)  # fmt: skip
HELP_GROUPS: tuple[tuple[str, str], ...] = (
    ("Run", "common"),
    ("Method and controller", "method"),
    ("Population", "population"),
    ("Evaluation and training", "run"),
    ("Mutation", "mutation"),
    *((name.upper(), name) for name in registered() if name in SECTIONS),  # each algorithm's own section
    ("Meta-environment: task pool, observation, reward", "meta_env"),
    ("Execution", "execution"),
    ("Logging, validation and checkpoints", "experiment"),
)
"""The headings of ``run --help-all`` (and ``config --help-all``), in order, and which settings each holds: the
common ones, the method's, the meta-environment's, the execution ones, else the settings of a config section."""


def help_group(section: str, name: str) -> str:
    """The ``HELP_GROUPS`` key a setting is listed under.

    :param section: the config section that holds the setting (``"run"``, ``"td3"``...).
    :param name: the setting's field name.
    """
    for key, names in (("common", COMMON), ("method", METHOD), ("meta_env", META_ENV), ("execution", EXECUTION)):
        if name in names:
            return key
    return section


HELP_ALL = "autorl_gym.help_all"
"""The ``ctx.meta`` key that tells a :class:`FoldedHelpCommand` to list every option group."""


class FoldedHelpCommand(cloup.Command):
    """A command whose ``--help`` lists its first option group (the common settings) and only names the others,
    with how many settings each holds; ``--help-all`` lists every one."""

    def format_params(self, ctx: click.Context, formatter: click.HelpFormatter) -> None:
        if ctx.meta.get(HELP_ALL):
            super().format_params(ctx, formatter)
            return
        folded = [group for group in self.option_groups[1:] if not group.hidden]
        for group in folded:
            group.hidden = True
        try:
            super().format_params(ctx, formatter)
        finally:
            for group in folded:
                group.hidden = False
        with formatter.section("More settings (each an option; --help-all lists them)"):
            formatter.write_text(", ".join(f"{group.title} ({len(group)})" for group in folded) + ".")


def _print_help_all(ctx: click.Context, param: click.Parameter, value: bool) -> None:
    if not value or ctx.resilient_parsing:
        return
    ctx.meta[HELP_ALL] = True
    click.echo(ctx.get_help(), color=ctx.color)
    ctx.exit()


def config_options(func):
    """A command decorator: every config field as an option, under the headings of :data:`HELP_GROUPS` (the common
    ones in the order of :data:`COMMON`), and ``--help-all``.

    :param func: the command's function; each option reaches it as a keyword named after its field (``None``: not
        given; :data:`NONE`: an explicit ``none``).
    :returns: ``func`` with the options attached.
    """
    fields = config_fields()
    choices = _name_choices()
    for title, key in reversed(HELP_GROUPS):
        chosen = [f for f in fields if help_group(f[0], f[1]) == key]
        if key == "common":  # in the order of COMMON
            chosen.sort(key=lambda f: COMMON.index(f[1]))
        func = cloup.option_group(title, *[_option_for(*f[1:], choices) for f in chosen])(func)
    return click.option(
        "--help-all",
        is_flag=True,
        expose_value=False,
        is_eager=True,
        callback=_print_help_all,
        help="Show every setting, under its heading, and exit.",
    )(func)


def _type_name(hint: Any) -> str:
    origin = typing.get_origin(hint)
    if origin is tuple:
        return f"list of {typing.get_args(hint)[0].__name__}"
    if origin is not None:
        inner = [a for a in typing.get_args(hint) if a is not type(None)][0]
        return f"{inner.__name__} or null"
    return hint.__name__


def config_reference() -> str:
    """The configuration reference as Markdown, generated from the dataclasses (docs/configuration.md embeds it)."""
    lines = []
    current = None
    for section, name, hint, default, doc in config_fields():
        if section != current:
            current = section
            klass = SECTIONS[section]
            lines += ["", f"**`{section}`** ({klass.__name__}): {klass.__doc__.strip()}", ""]
            lines += ["| field | type | default | meaning |", "|---|---|---|---|"]
        shown = list(default) if isinstance(default, tuple) else default
        lines.append(f"| `{name}` | {_type_name(hint)} | `{json.dumps(shown)}` | {doc.replace('|', '/')} |")
    return "\n".join(lines).strip() + "\n"
