"""A griffe extension for the API reference: the docstrings' Sphinx roles become links.

The docstrings cite objects as Sphinx does (``:class:`~uam.parallel.MergeParallelEnv```,
``:func:`uam.core.global_observation```, ``:meth:`action_masks```). Markdown has no such
roles, so each becomes an optional cross-reference of mkdocs-autorefs: a link where the
object is documented on the site, plain code where it is not (a private helper, a name of
another library). A name without its package is looked up in the scope of the object whose
docstring cites it, as Python would.
"""

from __future__ import annotations

import re

import griffe

ROLE = re.compile(r":(?:py:)?(?:class|func|meth|mod|data|attr|exc|obj|const):`(~?)([^`<>]+)`")
PACKAGES = ("uam", "uam_baselines", "uam_scripts")


def _canonical(obj: griffe.Object, path: str) -> str:
    """``path`` through the aliases it names (``uam.Scenario`` is ``uam.scenario.Scenario``)."""
    try:
        found = obj.modules_collection[path]
        return found.final_target.path if found.is_alias else found.path
    except Exception:  # noqa: BLE001 - not loaded, or not a documented object: keep it as written
        return path


def _identifier(obj: griffe.Object, target: str) -> str:
    if target.split(".")[0] in PACKAGES:
        return _canonical(obj, target)
    head, _, rest = target.partition(".")
    scope = obj
    while scope is not None:
        try:
            found = scope.resolve(head)
        except Exception:  # noqa: BLE001 - griffe raises several kinds; any means "not here"
            scope = scope.parent
            continue
        return _canonical(obj, f"{found}.{rest}" if rest else found)
    return target


def _rewrite(obj: griffe.Object) -> None:
    doc = obj.docstring
    if doc is not None and ":" in doc.value:

        def link(m: re.Match) -> str:
            short, target = m.group(1) == "~", m.group(2).strip()
            title = target.rsplit(".", 1)[-1] if short else target
            return f'<autoref identifier="{_identifier(obj, target)}" optional><code>{title}</code></autoref>'

        doc.value = ROLE.sub(link, doc.value)
    for member in obj.members.values():
        if not member.is_alias:
            _rewrite(member)


class SphinxRoles(griffe.Extension):
    """Rewrite the roles of every docstring of a package once it is loaded."""

    def on_package(self, *, pkg: griffe.Module, **kwargs: object) -> None:
        _rewrite(pkg)
