"""The help screen (`?`): every key the screen takes, what it does, and how to read the panels.
The same actions are in the command palette (ctrl+p)."""

from __future__ import annotations

from rich.table import Table
from rich.text import Text
from textual.app import ComposeResult
from textual.binding import Binding
from textual.containers import VerticalScroll
from textual.screen import ModalScreen
from textual.widgets import Static

#: (key, what it does), in the order shown; the app's bindings are checked against it
KEYS = (
    ("1 2 3 4", "switch sensor s1, s2, gyro1, gyro2 on or off for the filter"),
    ("u", "use the Unscented Kalman Filter"),
    ("p", "use the particle filter"),
    ("+ -", "more or fewer particles (256 .. 16384)"),
    ("s", "plot the next state (θ1, ω1, θ2, ω2)"),
    ("w", "plot window: 30 s, 2 min, 10 s"),
    ("r", "start or stop recording"),
    ("n", "go on recording into a new file"),
    ("z", "restart the filter from the next sample"),
    ("space", "replay: pause or play"),
    (".", "replay: one sample on, while paused"),
    ("[ ]", "replay: slower, faster"),
    ("← →", "replay: 5 s back, 5 s on"),
    ("ctrl+p", "command palette: every action by name"),
    ("?", "this help"),
    ("q", "quit (the appliance goes on running)"),
)

READING = (
    "States: meas is what the sensors give on their own (dim and * where the filter does not "
    "see it: the estimate beside it is the virtual sensor); ±σ is the filter's own doubt; "
    "rmse10s the estimate against the measurement over 10 s.",
    "Doubt: NIS against its 95% chi-square band (green inside, red above: the model does not "
    "explain the data, yellow below); MISMATCH when the consistency monitor has widened the "
    "sigmas; the payload the filter estimates; each sensor's rate, state and last value.",
    "Crane: the estimated pose in colour, the pose the cylinder sensors give in magenta.",
)


def help_text() -> Table:
    t = Table(box=None, show_header=False, pad_edge=False, expand=True)
    t.add_column("key", style="bold", no_wrap=True)
    t.add_column("action")
    for k, what in KEYS:
        t.add_row(k, what)
    return t


class HelpScreen(ModalScreen):
    """Every key and how to read the screen; any of escape, ? or q closes it."""

    DEFAULT_CSS = """
    HelpScreen { align: center middle; }
    HelpScreen > VerticalScroll {
        width: 90%; max-width: 96; height: 90%;
        border: round $primary; padding: 0 1; background: $surface;
    }
    """
    BINDINGS = [Binding("escape,question_mark,q", "dismiss", "close")]

    def compose(self) -> ComposeResult:
        with VerticalScroll():
            yield Static(Text("boomstate: keys", "bold"))
            yield Static(help_text())
            for para in READING:
                yield Static(Text("\n" + para))

    def on_mount(self) -> None:
        self.query_one(VerticalScroll).border_title = "help (escape closes)"
