"""A one-line progress bar on stderr (redrawn on a terminal; one line at the end in a log)."""

import sys


class Progress:
    """Call with the fraction done, 0 to 1."""

    def __init__(self, label: str, stream=None):
        self.label = label
        self.stream = sys.stderr if stream is None else stream
        self._shown = -1

    def __call__(self, fraction: float, note: str = '') -> None:
        percent = int(min(max(fraction, 0.0), 1.0) * 100)
        if percent == self._shown or (percent < 100 and not self.stream.isatty()):
            return
        self._shown = percent
        bar = '#' * (percent // 5)
        end = '\n' if percent >= 100 else ''
        self.stream.write(f'\r{self.label:<34} [{bar:<20}] {percent:3d}% {note}{end}')
        self.stream.flush()
