"""Self-contained HTML reports: text, tables and matplotlib figures
embedded as base64 PNG (no external files). Used by ``sweep`` and
``paper``; written atomically by the caller (``atomic.py``)."""
from __future__ import annotations

import base64
import html
import io
from dataclasses import dataclass, field

import matplotlib

matplotlib.use("Agg")  # headless: no display on the build machines
import matplotlib.pyplot as plt  # noqa: E402

_CSS = """body{font-family:system-ui,sans-serif;max-width:1100px;margin:2em auto;padding:0 1em;color:#222}
table{border-collapse:collapse;margin:1em 0;font-size:90%}td,th{border:1px solid #bbb;padding:3px 8px;text-align:right}
th{background:#eee}td.l,th.l{text-align:left}img{max-width:100%;display:block;margin:1em 0}
.bad{color:#a00;font-weight:bold}.good{color:#070;font-weight:bold}code{background:#f4f4f4}"""


@dataclass
class Report:
    """An HTML page built from parts; ``html()`` returns the whole text.

    Deterministic for identical content (no timestamps; PNG metadata off)."""

    title: str
    parts: list = field(default_factory=list)

    def heading(self, text: str, level: int = 2) -> None:
        self.parts.append(f"<h{level}>{html.escape(text)}</h{level}>")

    def text(self, text: str, cls: str | None = None) -> None:
        c = f' class="{cls}"' if cls else ""
        self.parts.append(f"<p{c}>{html.escape(text)}</p>")

    def table(self, headers, rows, fmt: str = "{:.4g}") -> None:
        """Rows of cells; floats are formatted with ``fmt``, strings left-aligned."""
        def cell(v, tag):
            if isinstance(v, float):
                return f"<{tag}>{html.escape(fmt.format(v))}</{tag}>"
            return f'<{tag} class="l">{html.escape(str(v))}</{tag}>'
        out = ["<table><tr>" + "".join(cell(h, "th") for h in headers) + "</tr>"]
        out += ["<tr>" + "".join(cell(v, "td") for v in r) + "</tr>" for r in rows]
        self.parts.append("".join(out) + "</table>")

    def figure(self, fig, caption: str = "") -> None:
        """Embed a matplotlib figure as PNG and close it."""
        buf = io.BytesIO()
        fig.savefig(buf, format="png", dpi=90, bbox_inches="tight", metadata={"Software": None})
        plt.close(fig)
        b64 = base64.b64encode(buf.getvalue()).decode("ascii")
        alt = html.escape(caption or "figure")
        self.parts.append(f'<figure><img alt="{alt}" src="data:image/png;base64,{b64}">'
                          f"<figcaption>{html.escape(caption)}</figcaption></figure>")

    def html(self) -> str:
        body = "\n".join(self.parts)
        return (f"<!DOCTYPE html>\n<html><head><meta charset=\"utf-8\"><title>{html.escape(self.title)}</title>"
                f"<style>{_CSS}</style></head><body><h1>{html.escape(self.title)}</h1>\n{body}\n</body></html>\n")


def pole_map_figure(panels, xlabel: str = "Re", ylabel: str = "Im", zoom: bool = True,
                    panel_size=(5.5, 4.5)):
    """Pole maps side by side (generic helper).

    panels : list of ``(title, boundaries, poles)``; ``boundaries`` a list
        of ``(label, complex points)`` drawn as closed curves, ``poles`` a
        list of ``(label, complex points, marker)`` drawn as markers.
    zoom : limit the axes to the poles (plus a margin) instead of the whole
        boundary -- poles of sampled thermal systems crowd one corner.
    Returns the matplotlib figure (pass it to :meth:`Report.figure`)."""
    import numpy as np

    n = max(1, len(panels))
    fig, axs = plt.subplots(1, n, figsize=(panel_size[0] * n, panel_size[1]), squeeze=False)
    for ax, (title, boundaries, poles) in zip(axs[0], panels):
        for i, (label, pts) in enumerate(boundaries):
            pts = np.asarray(pts, dtype=complex)
            pts = pts[np.isfinite(pts)]
            if pts.size:
                c = np.append(pts, pts[:1])
                ax.plot(c.real, c.imag, ("-", "--", ":", "-.")[i % 4], lw=1.4, color=f"C{i + 2}", label=label)
        allp = []
        for j, (label, pts, marker) in enumerate(poles):
            pts = np.asarray(pts, dtype=complex)
            pts = pts[np.isfinite(pts)]
            allp.append(pts)
            ax.plot(pts.real, pts.imag, marker, ls="none", ms=7, mfc="none" if marker == "o" else None,
                    color=f"C{j}", label=label)
        allp = np.concatenate(allp) if allp else np.array([], complex)
        if zoom and allp.size:
            x0, x1 = allp.real.min(), allp.real.max()
            y0, y1 = allp.imag.min(), allp.imag.max()
            dx = max(x1 - x0, 1e-12)
            dy = max(y1 - y0, dx * 0.5)
            ax.set_xlim(x0 - 0.25 * dx, x1 + 0.25 * dx)
            ax.set_ylim(min(y0, -dy / 2) - 0.25 * dy, max(y1, dy / 2) + 0.25 * dy)
        ax.axvline(0.0, color="k", lw=0.6)
        ax.axhline(0.0, color="k", lw=0.6)
        ax.set_title(title, fontsize=10)
        ax.set_xlabel(xlabel)
        ax.set_ylabel(ylabel)
        ax.grid(True, alpha=0.3)
        ax.legend(fontsize=7, loc="best")
    fig.tight_layout()
    return fig


def bullets(report: Report, items) -> None:
    """Append an unordered list of plain-text items to ``report``."""
    report.parts.append("<ul>" + "".join(f"<li>{html.escape(str(i))}</li>" for i in items) + "</ul>")
