"""A braille canvas as a pure function of what is drawn on it: every terminal cell holds a 2 x 4
grid of dots (U+2800..U+28FF), so lines are drawn at twice the columns and four times the
rows of the screen. Each cell takes the style of the last layer that set a dot in it (a cell
has one colour), so what is drawn last stands in front.
"""

from __future__ import annotations

import math

from rich.text import Text

#: the dot bit of (column 0..1, row 0..3) in a braille cell
DOT = ((0x01, 0x02, 0x04, 0x40), (0x08, 0x10, 0x20, 0x80))
BLANK = 0x2800


class BrailleCanvas:
    """width x height cells, (2 width) x (4 height) dots; dot (0, 0) at the top left."""

    def __init__(self, width: int, height: int):
        self.width, self.height = width, height
        self.bits = [[0] * width for _ in range(height)]
        self.styles: list[list[str | None]] = [[None] * width for _ in range(height)]
        self.text: dict[tuple[int, int], tuple[str, str | None]] = {}

    @property
    def dots(self) -> tuple[int, int]:
        return 2 * self.width, 4 * self.height

    def dot(self, x: float, y: float, style: str | None = None) -> None:
        """Set the dot nearest (x, y) in dot units; outside the canvas nothing."""
        if not (math.isfinite(x) and math.isfinite(y)):
            return
        i, j = round(x), round(y)
        if not (0 <= i < 2 * self.width and 0 <= j < 4 * self.height):
            return
        c, r = i // 2, j // 4
        self.bits[r][c] |= DOT[i % 2][j % 4]
        self.styles[r][c] = style

    def line(self, x0: float, y0: float, x1: float, y1: float, style: str | None = None,
             thick: bool = False) -> None:
        """A straight line between two points in dot units (thick: three dots wide)."""
        n = int(max(abs(x1 - x0), abs(y1 - y0), 1.0)) * 2
        if n > 100_000:  # a point far off the canvas: nothing sensible to draw
            return
        for k in range(n + 1):
            x = x0 + (x1 - x0) * k / n
            y = y0 + (y1 - y0) * k / n
            self.dot(x, y, style)
            if thick:
                self.dot(x + 1, y, style)
                self.dot(x, y + 1, style)

    def circle(self, x: float, y: float, r: float, style: str | None = None,
               filled: bool = True) -> None:
        """A disc (or ring) of radius r dots centred on (x, y)."""
        rr = max(r, 0.5)
        for j in range(int(-rr) - 1, int(rr) + 2):
            for i in range(int(-rr) - 1, int(rr) + 2):
                d = math.hypot(i, j)
                if d <= rr and (filled or d > rr - 1.0):
                    self.dot(x + i, y + j, style)

    def label(self, col: int, row: int, s: str, style: str | None = None) -> None:
        """Text written over the dots, one character per cell from (col, row)."""
        for k, ch in enumerate(s):
            if 0 <= col + k < self.width and 0 <= row < self.height:
                self.text[(col + k, row)] = (ch, style)

    def render(self) -> Text:
        out = Text()
        for r in range(self.height):
            for c in range(self.width):
                if (c, r) in self.text:
                    ch, st = self.text[(c, r)]
                    out.append(ch, st)
                else:
                    out.append(chr(BLANK + self.bits[r][c]), self.styles[r][c])
            if r < self.height - 1:
                out.append("\n")
        return out
