"""Docstrings of the library in python-control's (numpydoc) manner, checked with `inspect` on the imported modules.

For `minifab.control` and `minifab.layouts`, every public class, function and method (public: its name has no
leading underscore; it is defined in the module, not imported) has a docstring, and:

- where its signature has parameters (a class: its constructor's, a dataclass: its fields), the ``Parameters``
  section names exactly them (``self``/``cls`` excluded, keyword-only included, ``*args``/``**kwargs`` spelt so), in
  signature order, each with a type (``name : type``) and an indented description;
- a function or method that returns a value (a ``return`` with a value in its own body) has a ``Returns`` section
  (``Yields`` for a generator).

Properties need a docstring only. For `minifab.protocol`, every public class, function and method has a
docstring. Each package is one test case; a failure lists every offender as ``module.qualname: problem / problem``.
The control and layouts modules also declare ``__all__``: exactly the public names they define.
"""

from __future__ import annotations

import ast
import dataclasses
import enum
import functools
import importlib
import inspect
import pkgutil
from collections.abc import Iterator
from types import ModuleType

import pytest


@dataclasses.dataclass
class Member:
    """One public object to check: where it lives, its own docstring and what its signature asks of it."""

    name: str  # module.qualname
    doc: str | None
    params: list[str] | None  # None: no signature to check (properties, builtin constructors, enums, protocols)
    returns: str | None = None  # "Returns" or "Yields" if the body returns or yields a value


# --- what to check ------------------------------------------------------------------------------------------------
def package_modules(package: str) -> list[ModuleType]:
    """The package and every module below it, imported (an import error fails the test, it is not skipped)."""

    def fail(name: str) -> None:
        raise ImportError(f"cannot import {name} while walking {package}")

    root = importlib.import_module(package)
    found = [root]
    for info in pkgutil.walk_packages(root.__path__, package + ".", onerror=fail):
        found.append(importlib.import_module(info.name))
    return found


def public(name: str) -> bool:
    return not name.startswith("_")


def is_function(obj) -> bool:
    return callable(obj) and inspect.isfunction(inspect.unwrap(obj))


def own_class_doc(cls: type) -> str | None:
    """The class's own docstring: not a base class's, nor the one `dataclass` or `namedtuple` make up."""
    doc = cls.__dict__.get("__doc__")
    if not isinstance(doc, str):
        return None
    if dataclasses.is_dataclass(cls):
        try:
            made_up = cls.__name__ + str(inspect.signature(cls)).replace(" -> None", "")
        except (TypeError, ValueError):
            made_up = None
        if doc == made_up:
            return None
    fields = cls.__dict__.get("_fields")
    if isinstance(fields, tuple) and doc == f"{cls.__name__}({repr(fields).replace(chr(39), '')[1:-1]})":
        return None
    return doc


def parameter_names(signature: inspect.Signature, *, bound: bool) -> list[str]:
    """The names a Parameters section must list: ``*args``/``**kwargs`` spelt so; the first one dropped if bound."""
    params = list(signature.parameters.values())
    if bound and params and params[0].kind in (params[0].POSITIONAL_ONLY, params[0].POSITIONAL_OR_KEYWORD):
        params = params[1:]
    prefix = {inspect.Parameter.VAR_POSITIONAL: "*", inspect.Parameter.VAR_KEYWORD: "**"}
    return [prefix.get(p.kind, "") + p.name for p in params]


def constructor_params(cls: type) -> list[str] | None:
    """The constructor's parameters (a dataclass: its fields), or None where Python cannot tell or they are not the
    class's to document (a builtin constructor, an enum, a typing.Protocol)."""
    if issubclass(cls, enum.Enum) or getattr(cls, "_is_protocol", False):
        return None
    try:
        return parameter_names(inspect.signature(cls), bound=False)
    except (TypeError, ValueError):  # e.g. an exception class that keeps BaseException's constructor
        return None


class ReturnFinder:
    """Whether a function returns (or yields) a value, read from its module's source with `ast`."""

    def __init__(self, module: ModuleType) -> None:
        self.nodes: dict[int, ast.FunctionDef | ast.AsyncFunctionDef] = {}
        try:
            tree = ast.parse(inspect.getsource(module))
        except (OSError, TypeError):
            return
        for node in ast.walk(tree):
            if isinstance(node, ast.FunctionDef | ast.AsyncFunctionDef):
                self.nodes[node.lineno] = node
                for decorator in node.decorator_list:
                    self.nodes.setdefault(decorator.lineno, node)

    def __call__(self, func) -> str | None:
        code = getattr(inspect.unwrap(func), "__code__", None)
        node = self.nodes.get(code.co_firstlineno) if code is not None else None
        if node is None:
            return None
        found = None
        stack = list(node.body)
        while stack:
            child = stack.pop()
            if isinstance(child, ast.FunctionDef | ast.AsyncFunctionDef | ast.ClassDef | ast.Lambda):
                continue  # a nested scope returns for itself
            if isinstance(child, ast.Yield | ast.YieldFrom):
                return "Yields"
            if isinstance(child, ast.Return) and child.value is not None and not (
                isinstance(child.value, ast.Constant) and child.value.value is None
            ):
                found = "Returns"
            stack.extend(ast.iter_child_nodes(child))
        return found


def class_members(module: ModuleType, cls: type, returns: ReturnFinder) -> Iterator[Member]:
    """The class and its public methods, class/static methods, properties and nested classes (its own, not
    inherited)."""
    prefix = f"{module.__name__}.{cls.__qualname__}"
    yield Member(prefix, own_class_doc(cls), constructor_params(cls))
    for name, attr in vars(cls).items():
        if not public(name):
            continue
        if isinstance(attr, staticmethod | classmethod):
            func = attr.__func__
            yield Member(f"{prefix}.{name}", func.__doc__,
                         parameter_names(inspect.signature(func), bound=isinstance(attr, classmethod)),
                         returns(func))
        elif isinstance(attr, property | functools.cached_property):
            yield Member(f"{prefix}.{name}", attr.__doc__, None)
        elif is_function(attr):
            yield Member(f"{prefix}.{name}", attr.__doc__, parameter_names(inspect.signature(attr), bound=True),
                         returns(attr))
        elif inspect.isclass(attr) and attr.__qualname__ == f"{cls.__qualname__}.{name}":
            yield from class_members(module, attr, returns)


def module_members(module: ModuleType) -> Iterator[Member]:
    """Every public class and function defined in the module (aliases and imported names skipped), with the members
    of each class."""
    returns = ReturnFinder(module)
    for name, obj in vars(module).items():
        if not public(name) or getattr(obj, "__module__", None) != module.__name__:
            continue
        if getattr(obj, "__qualname__", None) != name:
            continue  # an alias, or an object made elsewhere
        if inspect.isclass(obj):
            yield from class_members(module, obj, returns)
        elif is_function(obj):
            yield Member(f"{module.__name__}.{name}", obj.__doc__, parameter_names(inspect.signature(obj), bound=False),
                         returns(obj))


# --- numpydoc sections ----------------------------------------------------------------------------------------------
def sections(doc: str) -> dict[str, list[str]]:
    """The docstring's numpydoc sections (title underlined with dashes) and their lines."""
    lines = inspect.cleandoc(doc).splitlines()
    starts = [i for i in range(len(lines) - 1)
              if lines[i].strip() and len(lines[i + 1].strip()) >= 3 and set(lines[i + 1].strip()) == {"-"}]
    found: dict[str, list[str]] = {}
    for k, i in enumerate(starts):
        end = starts[k + 1] if k + 1 < len(starts) else len(lines)
        found[lines[i].strip()] = lines[i + 2:end]
    return found


@dataclasses.dataclass
class Entry:
    """One line ``name[, name…] : type`` of a Parameters section and whether a description follows it."""

    names: list[str]
    type: str
    described: bool = False


def parameter_entries(lines: list[str]) -> list[Entry]:
    entries: list[Entry] = []
    for line in lines:
        if not line.strip():
            continue
        if line[0].isspace():
            if entries:
                entries[-1].described = True
            continue
        names, _, type_ = line.partition(":")
        entries.append(Entry([n.strip().replace("\\", "") for n in names.split(",") if n.strip()], type_.strip()))
    return entries


def numpydoc_problems(member: Member) -> list[str]:
    """What the member's docstring lacks: a docstring, parameter names (missing, extra, repeated, out of order),
    types and descriptions, a Returns section."""
    if not (member.doc and member.doc.strip()):
        return ["missing docstring"]
    found = sections(member.doc)
    problems = []
    expected = member.params or []
    if member.params is not None and (expected or "Parameters" in found):
        if "Parameters" not in found:
            return [f"missing Parameters section ({', '.join(expected)})"]
        entries = parameter_entries(found["Parameters"])
        documented = [n for e in entries for n in e.names]
        missing = [n for n in expected if n not in documented]
        extra = [n for n in documented if n not in expected]
        repeated = sorted({n for n in documented if documented.count(n) > 1})
        if missing:
            problems.append(f"missing {', '.join(missing)}")
        if extra:
            problems.append(f"extra {', '.join(extra)}")
        if repeated:
            problems.append(f"repeated {', '.join(repeated)}")
        if not (missing or extra or repeated) and documented != expected:
            problems.append(f"out of order ({', '.join(documented)}; signature: {', '.join(expected)})")
        untyped = [n for e in entries if not e.type for n in e.names]
        undescribed = [n for e in entries if not e.described for n in e.names]
        if untyped:
            problems.append(f"no type for {', '.join(untyped)}")
        if undescribed:
            problems.append(f"no description for {', '.join(undescribed)}")
    if member.returns and member.returns not in found:
        problems.append(f"missing {member.returns} section")
    return problems


def offenders(members: list[Member], check) -> list[str]:
    return [f"{m.name}: {' / '.join(problems)}" for m in members if (problems := check(m))]


def report(package: str, members: list[Member], bad: list[str], what: str) -> str:
    return f"{package}: {len(bad)} of {len(members)} public objects lack {what}:\n" + "\n".join(bad)


# --- the tests ------------------------------------------------------------------------------------------------------
@pytest.mark.parametrize("package", ["minifab.control", "minifab.layouts"])
def test_numpydoc_parameters(package):
    members = [m for module in package_modules(package) for m in module_members(module)]
    checked = sum(bool(m.params) for m in members)
    print(f"{package}: {len(members)} public objects, {checked} Parameters sections compared with a signature")
    assert members and checked, f"{package}: nothing to check (is the package empty?)"
    bad = offenders(members, numpydoc_problems)
    assert not bad, report(package, members, bad, "numpydoc docstrings")


@pytest.mark.parametrize("package", ["minifab.protocol"])
def test_every_public_name_has_a_docstring(package):
    members = [m for module in package_modules(package) for m in module_members(module)]
    assert members, f"{package}: nothing to check (is the package empty?)"
    bad = offenders(members, lambda m: [] if m.doc and m.doc.strip() else ["missing docstring"])
    assert not bad, report(package, members, bad, "a docstring")


def defined_public_names(module: ModuleType) -> list[str]:
    """Public names a module's top level defines (def, class, assignment), in order; imports excluded."""
    names: list[str] = []
    for node in ast.parse(inspect.getsource(module)).body:
        if isinstance(node, ast.FunctionDef | ast.AsyncFunctionDef | ast.ClassDef):
            targets = [node.name]
        elif isinstance(node, ast.Assign | ast.AnnAssign):
            nodes = node.targets if isinstance(node, ast.Assign) else [node.target]
            targets = [n.id for t in nodes for n in ast.walk(t) if isinstance(n, ast.Name)]
        else:
            continue
        names += [n for n in targets if public(n) and n not in names]
    return names


@pytest.mark.parametrize("package", ["minifab.control", "minifab.layouts"])
def test_modules_declare_all(package):
    bad = []
    for module in package_modules(package):
        defined = defined_public_names(module)
        declared = getattr(module, "__all__", None)
        if declared is None:
            if defined:
                bad.append(f"{module.__name__}: no __all__ (defines {', '.join(defined)})")
            continue
        missing = [n for n in defined if n not in declared]
        extra = [n for n in declared if n not in defined]
        if missing or extra:
            bad.append(f"{module.__name__}: __all__ " + " / ".join(
                part for part in (missing and f"missing {', '.join(missing)}", extra and f"extra {', '.join(extra)}")
                if part))
    assert not bad, f"{package} modules' __all__ must list exactly the public names they define:\n" + "\n".join(bad)
