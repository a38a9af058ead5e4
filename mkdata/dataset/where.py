"""The ``--where`` filter of the catalog: a small expression language evaluated by mkdata itself.

A user's filter never reaches ``DataFrame.query``, ``eval`` or numexpr: it is parsed with Python's
``ast`` (parsing runs nothing) and only the nodes below are evaluated, on the catalog's columns:

- column names (``label``, ``recon_rmse``, ...) and literals: strings, numbers, ``True``,
  ``False``, ``None``, and lists or tuples of literals;
- comparisons ``== != < <= > >=``, chained (``0.01 < recon_rmse < 0.05``), ``in`` / ``not in``
  a list, ``is None`` / ``is not None``;
- ``and``, ``or``, ``not`` and their pandas spellings ``&``, ``|``, ``~``; parentheses;
- arithmetic ``+ - * /`` and unary minus on numbers and columns;
- the functions of :data:`FUNCTIONS`: ``isnull(col)``, ``notnull(col)``, ``contains(col, 'text')``,
  ``startswith(col, 'text')``, ``endswith(col, 'text')``, ``lower(col)``, ``abs(col)``.

Anything else (attributes, subscripts, ``@`` references, other names, other calls, lambdas,
comprehensions) is refused with :class:`~mkdata.errors.SchemaError`, before any evaluation.
"""

from __future__ import annotations

import ast
import operator

import pandas as pd

from mkdata.errors import SchemaError

MAX_LENGTH = 2000
MAX_NODES = 500


def _isnull(x):
    return x.isna() if isinstance(x, pd.Series) else pd.isna(x)


def _notnull(x):
    return ~_isnull(x) if isinstance(x, pd.Series) else not pd.isna(x)


def _text(x, name):
    if not isinstance(x, pd.Series):
        raise SchemaError(f"{name}() takes a column first")
    return x.astype("string")


def _contains(x, text):
    return (
        _text(x, "contains")
        .str.contains(_literal_text(text, "contains"), regex=False)
        .fillna(False)
        .astype(bool)
    )


def _startswith(x, text):
    return (
        _text(x, "startswith")
        .str.startswith(_literal_text(text, "startswith"))
        .fillna(False)
        .astype(bool)
    )


def _endswith(x, text):
    return (
        _text(x, "endswith")
        .str.endswith(_literal_text(text, "endswith"))
        .fillna(False)
        .astype(bool)
    )


def _lower(x):
    return _text(x, "lower").str.lower()


def _literal_text(text, name):
    if not isinstance(text, str):
        raise SchemaError(f"{name}() takes a text literal second")
    return text


#: The functions a filter may call: name -> (number of arguments, implementation).
FUNCTIONS = {
    "isnull": (1, _isnull),
    "notnull": (1, _notnull),
    "contains": (2, _contains),
    "startswith": (2, _startswith),
    "endswith": (2, _endswith),
    "lower": (1, _lower),
    "abs": (1, abs),
}
_COMPARE = {
    ast.Eq: operator.eq,
    ast.NotEq: operator.ne,
    ast.Lt: operator.lt,
    ast.LtE: operator.le,
    ast.Gt: operator.gt,
    ast.GtE: operator.ge,
}
_ARITH = {
    ast.Add: operator.add,
    ast.Sub: operator.sub,
    ast.Mult: operator.mul,
    ast.Div: operator.truediv,
}


def parse_where(expression: str, columns) -> ast.Expression:
    """Parse and check a filter against the allowed grammar and ``columns``; raises
    :class:`SchemaError` naming what is not allowed."""
    if not isinstance(expression, str) or not expression.strip():
        raise SchemaError("--where is empty")
    if len(expression) > MAX_LENGTH:
        raise SchemaError(f"--where is longer than {MAX_LENGTH} characters")
    try:
        tree = ast.parse(expression.strip(), mode="eval")
    except (SyntaxError, ValueError, RecursionError, MemoryError) as exc:
        raise SchemaError(
            f"--where {expression!r} is not an expression ({getattr(exc, 'msg', exc)})"
        ) from None
    nodes = list(ast.walk(tree))
    if len(nodes) > MAX_NODES:
        raise SchemaError(f"--where has more than {MAX_NODES} parts")
    known = set(columns)
    callees = {id(node.func) for node in nodes if isinstance(node, ast.Call)}
    for node in nodes:
        if isinstance(node, ast.Name):
            if node.id not in known and node.id not in FUNCTIONS:
                raise SchemaError(
                    f"--where: unknown column {node.id!r}; known: {', '.join(sorted(known))}"
                )
        elif isinstance(node, ast.Call):
            if not isinstance(node.func, ast.Name) or node.func.id not in FUNCTIONS:
                raise SchemaError(
                    f"--where: only the functions {', '.join(FUNCTIONS)} may be called"
                )
            if node.keywords:
                raise SchemaError("--where: functions take no keyword arguments")
            arity = FUNCTIONS[node.func.id][0]
            if len(node.args) != arity:
                raise SchemaError(
                    f"--where: {node.func.id}() takes {arity} argument{'s' if arity > 1 else ''}"
                )
        elif isinstance(node, ast.Constant):
            if not isinstance(node.value, (str, int, float, bool, type(None))):
                raise SchemaError(f"--where: literal {node.value!r} is not allowed")
        elif not isinstance(
            node,
            (
                ast.Expression,
                ast.BoolOp,
                ast.And,
                ast.Or,
                ast.UnaryOp,
                ast.Not,
                ast.Invert,
                ast.USub,
                ast.UAdd,
                ast.BinOp,
                ast.BitAnd,
                ast.BitOr,
                ast.Compare,
                ast.List,
                ast.Tuple,
                ast.Load,
                ast.In,
                ast.NotIn,
                ast.Is,
                ast.IsNot,
                *_COMPARE,
                *_ARITH,
            ),
        ):
            raise SchemaError(
                f"--where: {type(node).__name__.lower()} is not allowed (see the grammar in "
                "docs/datasets.md)"
            )
        if (
            isinstance(node, ast.Name)
            and node.id in FUNCTIONS
            and node.id not in known
            and id(node) not in callees
        ):
            raise SchemaError(
                f"--where: {node.id} is a function, call it as {node.id}(column)"
            )  # a value, not a call
    return tree


def filter_frame(frame: pd.DataFrame, expression: str) -> pd.DataFrame:
    """The rows of ``frame`` where ``expression`` (the grammar of this module) is true."""
    tree = parse_where(expression, frame.columns)
    try:
        mask = _eval(tree.body, frame)
    except SchemaError:
        raise
    except Exception as exc:  # noqa: BLE001 - only checked nodes run; pandas and pyarrow raise many kinds
        reason = str(exc).splitlines()[0] if str(exc) else type(exc).__name__
        raise SchemaError(f"--where {expression!r} cannot be evaluated ({reason})") from None
    if not isinstance(mask, pd.Series) or not (
        pd.api.types.is_bool_dtype(mask) or mask.dtype == object
    ):
        raise SchemaError(
            f"--where {expression!r} is not a condition on the columns (e.g. \"label == 'makeup'\")"
        )
    return frame[mask.fillna(False).astype(bool)]


def _truth(x):
    if isinstance(x, pd.Series):
        return x.fillna(False).astype(bool)
    if isinstance(x, bool):
        return x
    raise SchemaError("--where: and / or / not need conditions on both sides")


def _eval(node, frame: pd.DataFrame):
    if isinstance(node, ast.Constant):
        return node.value
    if isinstance(node, ast.Name):
        return frame[node.id]
    if isinstance(node, (ast.List, ast.Tuple)):
        values = [_eval(e, frame) for e in node.elts]
        if any(isinstance(v, pd.Series) for v in values):
            raise SchemaError("--where: a list holds literals only")
        return values
    if isinstance(node, ast.BoolOp):
        values = [_truth(_eval(v, frame)) for v in node.values]
        out = values[0]
        for v in values[1:]:
            out = (out & v) if isinstance(node.op, ast.And) else (out | v)
        return out
    if isinstance(node, ast.UnaryOp):
        value = _eval(node.operand, frame)
        if isinstance(node.op, (ast.Not, ast.Invert)):
            return ~_truth(value) if isinstance(value, pd.Series) else not _truth(value)
        return -value if isinstance(node.op, ast.USub) else +value
    if isinstance(node, ast.BinOp):
        left, right = _eval(node.left, frame), _eval(node.right, frame)
        if isinstance(node.op, (ast.BitAnd, ast.BitOr)):
            left, right = _truth(left), _truth(right)
            return (left & right) if isinstance(node.op, ast.BitAnd) else (left | right)
        if isinstance(left, (str, list)) or isinstance(right, (str, list)):
            raise SchemaError("--where: arithmetic is for numbers")
        return _ARITH[type(node.op)](left, right)
    if isinstance(node, ast.Compare):
        out = None
        left = _eval(node.left, frame)
        for op, right_node in zip(node.ops, node.comparators):
            right = _eval(right_node, frame)
            if isinstance(op, (ast.In, ast.NotIn)):
                if not isinstance(right, list) or not isinstance(left, pd.Series):
                    raise SchemaError("--where: use COLUMN in [literal, ...]")
                part = left.isin(right)
                part = ~part if isinstance(op, ast.NotIn) else part
            elif isinstance(op, (ast.Is, ast.IsNot)):
                if right is not None:
                    raise SchemaError("--where: 'is' compares with None only")
                part = _isnull(left) if isinstance(op, ast.Is) else _notnull(left)
            else:
                part = _COMPARE[type(op)](left, right)
            out = part if out is None else (_truth(out) & _truth(part))
            left = right
        return out
    if isinstance(node, ast.Call):
        _, function = FUNCTIONS[node.func.id]
        return function(*[_eval(a, frame) for a in node.args])
    raise SchemaError(
        f"--where: {type(node).__name__.lower()} is not allowed"
    )  # parse_where refused it already
