"""Input checks as rules: small classes that return findings, all run, all reported at once.

Modelled on OpenUSD's ``usdUtils.complianceChecker``: every rule is a class with a name, a
one-line :attr:`Rule.description` and the error class its error findings are raised as (which
fixes the exit code); a :class:`RuleSet` runs its rules in a fixed order on one subject and
collects every :class:`Problem`, so ``facedt-usd validate`` lists every problem of a shot at once
and ``facedt-usd process`` refuses it (before any solve) with the exit code of the first error.

Three rule sets run, in this order, before any landmark or solve work:

1. stage rules (:mod:`facedt_usd.usd.rules`, pxr): the layers, the job prim, the prims named as
   source and targets, blend-shape bindings and attribute types, read on the composed stage;
2. mesh rules (:mod:`facedt_usd.checks.mesh`): each mesh's arrays (points, topology, transform,
   landmark ids, degenerate or flipped triangles, unwelded seams);
3. job and output rules (:mod:`facedt_usd.checks.job`): the faces together (disjoint, roles) and
   the output folder.

A rule never raises for a bad input: it returns problems. A rule that crashes is a bug.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import ClassVar, Iterable, Iterator

from facedt_usd.errors import FaceDTError, JobError

__all__ = ["Problem", "Rule", "RuleSet", "errors_of", "raise_for", "SEVERITIES"]

SEVERITIES = ("info", "warning", "error")


@dataclass(frozen=True)
class Problem:
    """One finding of one rule.

    rule : the rule's name (``mesh-finite-points``...)
    severity : ``error`` (the run is refused), ``warning`` or ``info``
    prim : the prim path or file it concerns
    message : what is wrong and what to do about it
    error : the FaceDTError subclass an error is raised as (its exit code)
    """

    rule: str
    severity: str
    prim: str
    message: str
    error: type = FaceDTError

    @property
    def exit_code(self) -> int:
        return int(self.error.exit_code) if self.severity == "error" else 0

    def __str__(self) -> str:
        return f"[{self.severity}] {self.prim}: {self.message}"

    def to_dict(self) -> dict:
        return {"rule": self.rule, "severity": self.severity, "prim": self.prim,
                "message": self.message, "exit_code": self.exit_code}


class Rule:
    """Base of every check. Subclasses set :attr:`name`, :attr:`description` and
    :attr:`error`, and implement :meth:`check` as a generator of problems made with
    :meth:`fail`, :meth:`warn` or :meth:`note`."""

    name: ClassVar[str] = "rule"
    description: ClassVar[str] = ""
    error: ClassVar[type] = JobError

    def check(self, subject) -> Iterable[Problem]:  # pragma: no cover - abstract
        raise NotImplementedError

    def fail(self, prim, message: str, error: type | None = None) -> Problem:
        return Problem(self.name, "error", str(prim), message, error or self.error)

    def warn(self, prim, message: str) -> Problem:
        return Problem(self.name, "warning", str(prim), message, self.error)

    def note(self, prim, message: str) -> Problem:
        return Problem(self.name, "info", str(prim), message, self.error)


class RuleSet:
    """Rules run in the order given on one subject; every problem is collected.

    A deliberate :class:`FaceDTError` escaping a rule (a helper it calls raised) becomes an
    error problem of that rule instead of stopping the others.
    """

    def __init__(self, rules: Iterable[Rule]):
        self.rules = tuple(rules)

    def run(self, subject) -> list[Problem]:
        out: list[Problem] = []
        for rule in self.rules:
            out.extend(_safe(rule, subject))
        return out

    def describe(self) -> list[tuple[str, str]]:
        """(name, one-line description) of every rule, in run order."""
        return [(r.name, r.description) for r in self.rules]


def _safe(rule: Rule, subject) -> Iterator[Problem]:
    try:
        yield from rule.check(subject)
    except FaceDTError as exc:
        yield Problem(rule.name, "error", str(exc.prim or ""), exc.detail, type(exc))


def errors_of(problems: Iterable[Problem]) -> list[Problem]:
    return [p for p in problems if p.severity == "error"]


def raise_for(problems: list[Problem]) -> None:
    """Raise the first error problem as its FaceDTError subclass (message naming its prim and
    the count of the others); the full list is attached as ``exc.problems``. No-op without
    errors."""
    errs = errors_of(problems)
    if not errs:
        return
    first = errs[0]
    more = len(errs) - 1
    text = first.message + (f" (and {more} more problem{'s' if more > 1 else ''}: run "
                            "`facedt-usd validate` to list them all)" if more else "")
    exc = first.error(text, prim=first.prim or None)
    exc.problems = list(problems)
    raise exc
