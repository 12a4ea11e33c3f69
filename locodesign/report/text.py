"""Text from a problem file (design names, file names, solver words) as data, never markup.

A design may be named ``"x\\n![leak](/etc/hostname)"`` or ``"$\\frobnicate$"``
or ``"[bold]"``: each writer escapes such text for its own language --
Markdown (report.md, and report.html, which is rendered from it), matplotlib's
mathtext (plot labels) and rich's console markup -- and puts it on one line.
"""

from __future__ import annotations

import re

from ..errors import clip

# CommonMark lets any ASCII punctuation be escaped with a backslash; these are the
# ones that start markup ($ for renderers with math).  "|" is left to the table
# writer, which escapes it in cells (it is plain text elsewhere).
_MARKDOWN_SPECIAL = re.compile(r"([\\`*_{}\[\]()<>#+!~$&])")
LABEL_CHARS = 60   # a plot label longer than this is clipped (legends stay readable)


def markdown_text(text) -> str:
    """``text`` on one line with every Markdown-significant character escaped.

    Examples
    --------
    >>> markdown_text("x\\n![leak](/etc/hostname)")
    'x \\\\!\\\\[leak\\\\]\\\\(/etc/hostname\\\\)'
    """
    return _MARKDOWN_SPECIAL.sub(r"\\\1", " ".join(str(text).split()))


def plot_label(text) -> str:
    """``text`` as a matplotlib label: one line, clipped, no mathtext, not hidden.

    Examples
    --------
    >>> plot_label("$\\\\frobnicate$")
    '\\\\$\\\\frobnicate\\\\$'
    """
    label = clip(text, LABEL_CHARS).replace("$", r"\$")
    # matplotlib leaves labels that start with "_" out of legends.
    return " " + label if label.startswith("_") else label


def console_text(text) -> str:
    """``text`` for rich's console: markup such as ``[bold]`` printed as it is."""
    from rich.markup import escape

    return escape(" ".join(str(text).split()))
