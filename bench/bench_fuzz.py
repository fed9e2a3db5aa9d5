"""False accepts of the frame decoders under mutation: C and Python on the same bytes.

    python -m bench.bench_fuzz [--count 10000000] [--seed 1]

The C driver (firmware/test/fuzz_decoder.c) makes random valid frames, mutates each once
(1 to 8 bit flips, byte substitutions, insertions, deletions, splices), decodes them with the
firmware's decoder and writes every trial out; here the host's decoder (wmr_control.io.protocol)
decodes the same bytes. A false accept is a decoded payload that is not one of the trial's
sources. The suite runs 1 million trials (test/test_protocol.py), this benchmark 10 million.
"""

import argparse
import json
from pathlib import Path
import subprocess
import time
from typing import Dict

from wmr_control.io import protocol

REPO = Path(__file__).resolve().parents[1]
DRIVER = REPO / 'firmware' / 'build' / 'host' / 'fuzz_decoder'
CHUNK = 1 << 20


def build_driver() -> Path:
    """Build the C fuzz driver (make -C firmware fuzz) and give its path."""
    subprocess.run(['make', '-s', '-C', str(REPO / 'firmware'), 'fuzz'], check=True,
                   capture_output=True, timeout=300)
    return DRIVER


def _trials(stream):
    """Yield (source payloads, mutated bytes) from the driver's --emit output."""
    data = b''
    offset = 0
    while True:
        if len(data) - offset < 1024:
            more = stream.read(CHUNK)
            data = data[offset:] + more
            offset = 0
            if not data:
                return
        sources = data[offset]
        offset += 1
        payloads = []
        for _ in range(sources):
            length = data[offset]
            payloads.append(data[offset + 1:offset + 1 + length])
            offset += 1 + length
        length = data[offset]
        yield payloads, data[offset + 1:offset + 1 + length]
        offset += 1 + length


def fuzz(count: int, seed: int = 1) -> Dict[str, int]:
    """Run ``count`` trials through both decoders; give the counts of accepts."""
    driver = build_driver()
    process = subprocess.Popen([str(driver), str(seed), str(count), '--emit'],
                               stdout=subprocess.PIPE, stderr=subprocess.PIPE)
    trials = accepted = false_accepts = 0
    for payloads, mutated in _trials(process.stdout):
        trials += 1
        for record in protocol.FrameDecoder().feed(mutated):
            accepted += 1
            if record.payload() not in payloads:
                false_accepts += 1
    summary = process.stderr.read().decode()
    process.wait()
    fields = summary.split()
    c_counts = {fields[i]: int(fields[i + 1]) for i in range(0, len(fields) - 1, 2)}
    return {'trials': trials, 'mutated': c_counts['mutated'],
            'c_accepted': c_counts['c_accepted'], 'c_false_accepts': c_counts['c_false_accepts'],
            'python_accepted': accepted, 'python_false_accepts': false_accepts}


def main() -> None:
    """Run the fuzzer and print the counts as JSON."""
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument('--count', type=int, default=10_000_000)
    parser.add_argument('--seed', type=int, default=1)
    args = parser.parse_args()
    start = time.perf_counter()
    result = fuzz(args.count, args.seed)
    result['seconds'] = round(time.perf_counter() - start, 1)
    print(json.dumps(result))


if __name__ == '__main__':
    main()
