"""How results look in Jupyter and pandas: small HTML tables and DataFrames.

The objects people look at in a notebook (:class:`~locodesign.analysis.modal.ModalTable`,
:class:`~locodesign.design.Design`, :class:`~locodesign.evaluate.Evaluation`,
:class:`~locodesign.runner.RunResult`, :class:`~locodesign.sweep.SweepResult`) build their
``_repr_html_`` and ``to_dataframe()`` from the two helpers here.  pandas is optional
(``pip install "locodesign[pandas]"``); nothing here imports the rest of locodesign.
"""

from __future__ import annotations

import html
import math


def number_text(value, digits: int = 4) -> str:
    """A number as the notebook tables print it: ``digits`` significant digits, ``inf``, ``-``.

    Examples
    --------
    >>> number_text(-0.06432109), number_text(float("inf")), number_text(None), number_text(3)
    ('-0.06432', 'inf', '-', '3')
    """
    if value is None or (isinstance(value, float) and math.isnan(value)):
        return "-"
    if isinstance(value, (int, bool)) and not isinstance(value, float):
        return str(value)
    value = float(value)
    if math.isinf(value):
        return "inf" if value > 0 else "-inf"
    return f"{value:.{digits}g}"


def html_table(header: list[str], rows: list[list], caption: str | None = None) -> str:
    """An HTML table (every cell escaped; numbers through :func:`number_text`).

    Examples
    --------
    >>> html_table(["a", "b"], [["<x>", 0.5]])
    '<table><thead><tr><th>a</th><th>b</th></tr></thead><tbody><tr><td>&lt;x&gt;</td><td>0.5</td></tr></tbody></table>'
    """
    cell = lambda c: html.escape(number_text(c) if isinstance(c, (int, float)) and not isinstance(c, bool)
                                 else str(c))
    out = ["<table>"]
    if caption:
        out.append(f"<caption style='text-align:left'><b>{html.escape(caption)}</b></caption>")
    out.append("<thead><tr>" + "".join(f"<th>{html.escape(str(h))}</th>" for h in header) + "</tr></thead><tbody>")
    out += ["<tr>" + "".join(f"<td>{cell(c)}</td>" for c in row) + "</tr>" for row in rows]
    out.append("</tbody></table>")
    return "".join(out)


def dataframe(data, index=None, columns=None):
    """``pandas.DataFrame(data, index, columns)``, or a clear ImportError when pandas is absent."""
    try:
        import pandas
    except ImportError as e:   # optional: the rest of locodesign works without it
        raise ImportError('to_dataframe() needs pandas: pip install "locodesign[pandas]"') from e
    return pandas.DataFrame(data, index=index, columns=columns)
