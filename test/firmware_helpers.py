"""Building the firmware and running it in simavr under the project's harness."""

import os
from pathlib import Path
import re
import signal
import subprocess
import time

REPO = Path(__file__).resolve().parents[1]
FIRMWARE = REPO / 'firmware'
ELF = FIRMWARE / 'build' / 'wmr_firmware.elf'
HARNESS = FIRMWARE / 'build' / 'host' / 'wmr_harness'


def build() -> dict:
    """Make the firmware and the harness; return {'flash': bytes, 'ram': bytes}."""
    result = subprocess.run(['make', '-C', str(FIRMWARE), 'all', 'sim'], capture_output=True,
                            text=True, timeout=600)
    if result.returncode != 0:
        raise AssertionError(result.stdout[-3000:] + result.stderr[-3000:])
    sizes = dict(re.findall(r'^(flash|ram): (\d+) bytes', result.stdout, re.MULTILINE))
    return {key: int(value) for key, value in sizes.items()}


class Harness:
    """One simulated robot on a pty whose link path is ours alone."""

    def __init__(self, link: Path):
        self.link = Path(link)
        self.process = None

    def start(self) -> 'Harness':
        """Start it and wait (bounded) for the link to appear."""
        self.process = subprocess.Popen([str(HARNESS), str(ELF), str(self.link)],
                                        stdout=subprocess.DEVNULL, stderr=subprocess.PIPE,
                                        text=True)
        deadline = time.monotonic() + 10
        while not self.link.exists():
            if time.monotonic() > deadline or self.process.poll() is not None:
                raise AssertionError('the harness did not create its link')
            time.sleep(0.01)
        return self

    def kill(self) -> None:
        """SIGKILL, as if the board was unplugged."""
        self.process.send_signal(signal.SIGKILL)
        self.process.wait(timeout=10)
        if self.link.is_symlink():
            os.unlink(self.link)

    def stop(self) -> None:
        """SIGTERM and wait."""
        if self.process is not None and self.process.poll() is None:
            self.process.send_signal(signal.SIGTERM)
            try:
                self.process.wait(timeout=10)
            except subprocess.TimeoutExpired:
                self.process.kill()
