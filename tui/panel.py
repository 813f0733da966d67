"""Widgets drawn as lines of strips and repainted only in the lines that changed (the crane,
and the panels of fixed lines of rich text: the header, the state table, the doubt panel, the
timing and the keys). Static's way (rich text to Textual content, wrapped and formatted, every
line repainted at every update) was the costliest part of a frame once the plots were quick.
"""

from __future__ import annotations

from rich.text import Text
from textual.geometry import Region
from textual.strip import Strip
from textual.widget import Widget


class StripLines(Widget):
    """A widget drawn as lines of strips (``show_strips``), repainted only in the lines that
    changed: a line repainted costs Textual's compositor as much as drawing it."""

    def __init__(self, **kw):
        super().__init__(**kw)
        self._strips: list[Strip] = []
        self._width = -1

    def show_strips(self, strips: list[Strip], width: int) -> None:
        old, self._strips = self._strips, strips
        if width != self._width or len(old) != len(strips):
            self._width = width
            self.refresh()
            return
        changed = [Region(0, y, width, 1)
                   for y, (a, b) in enumerate(zip(old, strips, strict=True)) if a != b]
        if changed:
            self.refresh(*changed)

    def render_line(self, y: int) -> Strip:
        if 0 <= y < len(self._strips):
            return self._strips[y]
        return Strip.blank(self.content_size.width, self.rich_style)


class TextPanel(StripLines):
    """``update(text)`` shows the text's lines, each clipped to the panel's width (no
    wrapping: the panels are laid out in fixed columns)."""

    def __init__(self, **kw):
        super().__init__(**kw)
        self._text = Text()

    def update(self, text: Text | str) -> None:
        self._text = text if isinstance(text, Text) else Text(text)
        self._restrip()

    def render(self) -> Text:
        """The text shown (what a test reads; Textual draws from render_line)."""
        return self._text

    def on_resize(self, event) -> None:
        self._restrip()

    def _restrip(self) -> None:
        w = self.content_size.width
        if not self.is_mounted or w <= 0:
            return
        console = self.app.console
        self.show_strips([Strip(line.render(console, end=""), line.cell_len)
                          .crop_extend(0, w, None)
                          for line in self._text.split("\n", allow_blank=True)], w)
