"""Google-style docstrings on the public API: the callables in the ``__all__``
of the main modules have Args / Returns / Raises / Attributes sections, and
the names a section documents are the signature's (mkdocs.yml renders them
in Google style)."""

import dataclasses
import importlib
import inspect
import re

#: The modules whose ``__all__`` is the documented API (issue 50: at least 90 % of their callables).
MODULES = ("jaxvs.sim", "jaxvs.control", "jaxvs.estimation", "jaxvs.identify", "jaxvs.runtime", "jaxvs.io", "jaxvs.camera_file",
           "tuning")
#: The share that has sections whose names match: all of them (issue 50 asked for at least 90 %).
FLOOR = 1.0
_HEADER = re.compile(r"^(Args|Attributes|Returns|Yields|Raises):\s*$")
_ENTRY = re.compile(r"^(\*{0,2}\w+)(?:\s*\([^)]*\))?:(\s|$)")


def _sections(doc: str) -> dict:
    """Section name -> the names its entries document (the lines one indent in)."""
    out, current, indent = {}, None, None
    for line in (doc or "").splitlines():
        if _HEADER.match(line):
            current, indent = _HEADER.match(line).group(1), None
            out[current] = []
            continue
        if current is None or not line.strip():
            continue
        lead = len(line) - len(line.lstrip())
        if lead == 0:
            current = None
            continue
        indent = lead if indent is None else indent
        if lead == indent and current in ("Args", "Attributes"):
            m = _ENTRY.match(line.strip())
            if m:
                out[current].append(m.group(1).lstrip("*"))
    return out


def _documented_names(obj):
    """(the names the signature or fields give, the names the docstring documents), or None without sections."""
    sections = _sections(inspect.getdoc(obj))
    if not sections:
        return None
    if inspect.isclass(obj) and dataclasses.is_dataclass(obj):
        want = [f.name for f in dataclasses.fields(obj) if not f.name.startswith("_")]
        return want, sections.get("Attributes", [])
    if inspect.isclass(obj):
        if issubclass(obj, BaseException):
            return ["args"], sections.get("Attributes", [])
        obj = obj.__init__
    params = [p.name for p in inspect.signature(obj).parameters.values() if p.name not in ("self", "cls")]
    return params, sections.get("Args", [])


def _public_callables():
    seen, out = set(), []
    for name in MODULES:
        module = importlib.import_module(name)
        for attr in getattr(module, "__all__", ()):
            obj = getattr(module, attr)
            if (inspect.isfunction(obj) or inspect.isclass(obj)) and id(obj) not in seen:
                seen.add(id(obj))
                out.append((f"{name}.{attr}", obj))
    return out


def _problems(obj) -> str | None:
    """Why ``obj``'s docstring does not pass (None: it does)."""
    names = _documented_names(obj)
    if names is None:
        return "no Args / Returns / Raises / Attributes section"
    want, got = names
    if set(got) != set(want):
        missing, extra = [n for n in want if n not in got], [n for n in got if n not in want]
        return f"documents {got}; the signature has {want} (missing {missing}, not in it {extra})"
    return None


def test_the_checker_finds_a_stale_name_a_missing_one_and_no_sections():
    def documented(a, b):
        """Do it.

        Args:
            a: one.
            b (int): two, over
                two lines.
        """

    def stale(a, b):
        """Do it.

        Args:
            a: one.
            c: a name the signature no longer has.

        Returns:
            Nothing.
        """

    def plain(a):
        """Do it with ``a``."""

    assert _problems(documented) is None
    assert "missing ['b']" in _problems(stale) and "not in it ['c']" in _problems(stale)
    assert "no Args" in _problems(plain)

    @dataclasses.dataclass
    class Fields:
        """A record.

        Attributes:
            x: one.
        """

        x: int
        y: int
        _hidden: int = 0

    assert "missing ['y']" in _problems(Fields)


def test_the_public_api_has_google_sections_that_match_the_signatures():
    callables = _public_callables()
    problems = {name: _problems(obj) for name, obj in callables}
    wrong = {k: v for k, v in problems.items() if v is not None and not v.startswith("no ")}
    assert not wrong, "\n".join(f"{k}: {v}" for k, v in wrong.items())
    passing = sum(v is None for v in problems.values())
    assert passing / len(callables) >= FLOOR, (
        f"{passing} of {len(callables)} have sections; without: "
        + ", ".join(k for k, v in problems.items() if v is not None))
