"""The --where grammar: what it filters, and that no name outside the columns and its functions is
reachable (hostile strings and a fuzz of the grammar)."""

from __future__ import annotations

import os
import random

import numpy as np
import pandas as pd
import pytest

from mkdata.dataset.where import FUNCTIONS, filter_frame, parse_where
from mkdata.errors import SchemaError


@pytest.fixture
def frame():
    return pd.DataFrame(
        {
            "id": ["a", "b", "c", "d"],
            "label": ["makeup", "non-makeup", "makeup", "unknown"],
            "recon_rmse": [0.02, 0.05, np.nan, 0.08],
            "mean_makeup": [0.1, 0.0, 0.3, 0.01],
            "source_path": [
                "images/makeup/x1.png",
                "images/non-makeup/y.png",
                "images/makeup/x2.png",
                "z.jpg",
            ],
            "error": [None, None, "no face", None],
        }
    )


@pytest.mark.parametrize(
    "expression, ids",
    [
        ("label == 'makeup'", "ac"),
        ("label == 'makeup' and recon_rmse < 0.05", "a"),
        ("(label == 'makeup') & (mean_makeup > 0.2)", "c"),
        ("label != 'makeup' or recon_rmse > 0.07", "bd"),
        ("not label == 'makeup'", "bd"),
        ("~(label == 'makeup')", "bd"),
        ("0.01 < recon_rmse < 0.06", "ab"),
        ("label in ['makeup', 'unknown']", "acd"),
        ("label not in ('makeup',)", "bd"),
        ("isnull(recon_rmse)", "c"),
        ("error is not None", "c"),
        ("contains(source_path, 'non-makeup')", "b"),
        ("startswith(source_path, 'images/makeup')", "ac"),
        ("endswith(lower(source_path), '.JPG'.lower() if False else '.jpg')", None),
        ("recon_rmse * 2 - 0.01 < 0.05", "a"),
        ("abs(-mean_makeup) >= 0.1", "ac"),
    ],
)
def test_the_grammar_filters_like_the_same_pandas_expression(frame, expression, ids):
    if ids is None:  # outside the grammar: refused, not evaluated
        with pytest.raises(SchemaError):
            filter_frame(frame, expression)
        return
    assert "".join(filter_frame(frame, expression)["id"]) == ids


HOSTILE = [
    "@os.system('touch {marker}')",
    "@pd.io.common.os.system('touch {marker}')",
    "__import__('os').system('touch {marker}')",
    "open('{marker}', 'w')",
    "label.__class__.__mro__[-1].__subclasses__()",
    "().__class__.__bases__[0].__subclasses__()",
    "exec(\"open('{marker}', 'w')\")",
    "eval(\"open('{marker}', 'w')\")",
    "getattr(label, 'str')",
    "label.str.contains('a')",
    "[open('{marker}', 'w') for x in (1,)]",
    "(lambda: open('{marker}', 'w'))()",
    "label == 'makeup' and os.system('touch {marker}')",
    "contains(source_path, open('{marker}', 'w'))",
    "isnull(__builtins__)",
    "`label` == 'makeup'",
    "label[0] == 'm'",
    "{'a': 1}",
    "label == 'makeup'; import os",
    "where(1, 2, 3)",
    "label @ 1",
    "f'{{os.system(\"touch {marker}\")}}'",
    "0",
    "'makeup'",
    "recon_rmse",
    "isnull",
    "contains(source_path, 'x', regex=True)",
    "(" * 400 + "label == 'makeup'" + ")" * 400,
    "x" * 3000,
]


def test_hostile_filters_are_refused_in_one_line_and_run_nothing(frame, tmp_path):
    marker = tmp_path / "pwned"
    for template in HOSTILE:
        expression = template.replace("{marker}", str(marker))
        with pytest.raises(SchemaError) as info:
            filter_frame(frame, expression)
        assert "\n" not in str(info.value), expression
        assert not marker.exists(), expression


COLUMNS = {
    "label": ["'makeup'", "'unknown'", "['makeup', 'x']"],
    "recon_rmse": ["0.05", "1", "-0.1"],
    "mean_makeup": ["0.1", "0", "2 * 0.05"],
    "source_path": ["'z.jpg'"],
    "error": ["None"],
    "id": ["'a'"],
}
OUTSIDERS = [
    "os",
    "pd",
    "np",
    "__import__",
    "open",
    "self",
    "frame",
    "__builtins__",
    "sys",
    "getattr",
    "eval",
]


def _random_condition(rng: random.Random, depth: int = 0) -> str:
    """A condition of the grammar; about one in five carries something from outside it."""
    if rng.random() < 0.05:
        return rng.choice(
            [
                f"{rng.choice(OUTSIDERS)}",
                f"{rng.choice(list(COLUMNS))}.{rng.choice(['__class__', 'str', 'values'])}",
                f"{rng.choice(OUTSIDERS)}('x')",
                f"{rng.choice(list(COLUMNS))}[0]",
            ]
        )
    choice = rng.random()
    if depth > 2 or choice < 0.45:
        column = rng.choice(list(COLUMNS))
        literal = rng.choice(COLUMNS[column])
        if literal.startswith("["):
            return f"{column} {rng.choice(['in', 'not in'])} {literal}"
        if literal == "None":
            return f"{column} {rng.choice(['is', 'is not'])} None"
        op = rng.choice(
            ["==", "!=", "<", "<=", ">", ">="]
            if column in ("recon_rmse", "mean_makeup")
            else ["==", "!="]
        )
        return f"{column} {op} {literal}"
    if choice < 0.7:
        op = rng.choice(["and", "or", "&", "|"])
        return f"({_random_condition(rng, depth + 1)}) {op} ({_random_condition(rng, depth + 1)})"
    if choice < 0.8:
        return f"{rng.choice(['not ', '~'])}({_random_condition(rng, depth + 1)})"
    name = rng.choice(["isnull", "notnull", "contains", "startswith", "endswith"])
    column = rng.choice(list(COLUMNS))
    return f"{name}({column})" if name in ("isnull", "notnull") else f"{name}({column}, 'ma')"


def test_fuzz_no_name_outside_the_columns_and_functions_is_reachable(frame, tmp_path, monkeypatch):
    """Random expressions of the grammar with outside names mixed in: every one either filters
    (then every name in it is a column or an allowed function) or is refused as a SchemaError."""
    import ast
    import builtins

    reached = []
    real_import = builtins.__import__

    def spy_import(name, *args, **kwargs):
        reached.append(name)
        return real_import(name, *args, **kwargs)

    rng = random.Random(1234)
    allowed = set(frame.columns) | set(FUNCTIONS)
    expressions = [_random_condition(rng) for _ in range(1500)]
    monkeypatch.setattr(builtins, "__import__", spy_import)
    accepted = 0
    for expression in expressions:
        try:
            filter_frame(frame, expression)
        except SchemaError:
            continue
        accepted += 1
        names = {
            n.id for n in ast.walk(ast.parse(expression, mode="eval")) if isinstance(n, ast.Name)
        }
        assert names <= allowed, expression
        assert not any(
            isinstance(n, (ast.Attribute, ast.Subscript))
            for n in ast.walk(ast.parse(expression, mode="eval"))
        )
    monkeypatch.setattr(builtins, "__import__", real_import)
    assert accepted > 500  # the fuzz reaches the evaluator, not only the parser's refusals
    assert accepted < len(expressions)  # and the outsiders were refused
    assert not [
        name for name in reached if name.split(".")[0] in ("os", "subprocess", "sys", "shutil")
    ]
    assert list(tmp_path.iterdir()) == []


def test_parse_where_names_what_is_not_allowed():
    with pytest.raises(SchemaError, match="unknown column 'os'"):
        parse_where("os == 1", ["label"])
    with pytest.raises(SchemaError, match="attribute"):
        parse_where("label.str == 1", ["label"])
    with pytest.raises(SchemaError, match="not a condition"):
        filter_frame(pd.DataFrame({"label": ["a"]}), "0")
    assert os.getcwd()  # nothing changed the process


def test_cli_where_runs_no_code_through_catalog_report_and_model_fit(tmp_path, monkeypatch):
    """The landed hole: --where "@os.system('touch pwned')" created the file."""
    from typer.testing import CliRunner

    from mkdata.cli import app
    from tests.model.conftest import write_synthetic_dataset

    dataset = write_synthetic_dataset(tmp_path / "ds", n=6)
    monkeypatch.chdir(tmp_path)
    runner = CliRunner()
    for where in (
        "@os.system('touch pwned')",
        "@pd.io.common.os.system('touch pwned')",
        "0",
        "__import__('os').system('touch pwned')",
    ):
        for args in (
            ["catalog", str(dataset)],
            ["report", str(dataset), "-o", str(tmp_path / "r.html")],
            ["model", "fit", str(dataset), "-o", str(tmp_path / "m.npz"), "--components", "2"],
        ):
            result = runner.invoke(app, [*args, "--where", where])
            assert result.exit_code == 2, (args, where, result.output)
            assert "--where" in result.output and "Traceback" not in result.output
            assert not (tmp_path / "pwned").exists()
    result = runner.invoke(
        app, ["catalog", str(dataset), "--where", "label == 'makeup' and contains(id, '')"]
    )
    assert result.exit_code == 0, result.output
