"""Draw the robot's wiring from its description (firmware/wiring.yaml) with schemdraw.

    python tools/draw_wiring.py [--description firmware/wiring.yaml]
                                [--out docs/figures/wiring.svg]

Each part is a box with its pins labelled on its sides, its name above; each wire goes from
pin to pin in its colour: across, up or down at a channel of its own, across again.
The SVG comes out the same for the same description, so a test can tell it is current.
"""

import argparse
from pathlib import Path
import re
import sys
from typing import Dict, List

import yaml

ROOT = Path(__file__).resolve().parents[1]
DESCRIPTION = ROOT / 'firmware' / 'wiring.yaml'
OUT = ROOT / 'docs' / 'figures' / 'wiring.svg'
SIDES = ('left', 'right', 'top', 'bottom')
#: Where a part's first wire turns, and how far apart the next ones do [drawing units].
FIRST_CHANNEL = 0.5
CHANNEL = 0.3


def anchor_name(pin: str) -> str:
    """Give a pin's name as an anchor (letters, digits and _ only: + and - spelt out)."""
    spelt = pin.replace('+', '_plus').replace('-', '_minus')
    return 'pin_' + re.sub(r'[^0-9A-Za-z]', '_', spelt)


def pins_of(part: Dict) -> Dict[str, List[str]]:
    """Give a part's pins by side, top (or left) first, as the description lists them."""
    return {side: list(part[side]) for side in SIDES if part.get(side)}


def draw(description: Dict, out: Path) -> None:
    """Draw ``description`` (parts and wires, as firmware/wiring.yaml) into the SVG ``out``."""
    import schemdraw
    import schemdraw.elements as elm
    schemdraw.use('matplotlib' if out.suffix == '.png' else 'svg')   # a .png: to look at
    placed = {}
    with schemdraw.Drawing(show=False) as drawing:
        drawing.config(fontsize=9, lw=1.2)
        for name, part in description['parts'].items():
            pins = []
            for side, names in pins_of(part).items():
                # schemdraw lists a side's pins from its bottom (or left) up: reversed, the
                # description's order is top first.
                ordered = names if side in ('top', 'bottom') else list(reversed(names))
                pins += [elm.IcPin(name=str(pin), side=side, anchorname=anchor_name(str(pin)))
                         for pin in ordered]
            box = elm.Ic(pins=pins, pinspacing=0.8, edgepadH=0.4, edgepadW=1.6)
            box.anchor('center').at(tuple(part['at']))
            box.label(part['label'], loc='top', fontsize=10)
            placed[name] = drawing.add(box)
        # Each wire leaving a part turns at a channel of its own, CHANNEL apart; the one
        # leaving highest turns furthest away, so that wires going down never cross there.
        ends = [(_end(placed, start), _end(placed, end), colour)
                for start, end, colour in description['wires']]
        for part in dict.fromkeys(start.partition('.')[0] for start, _, _ in
                                  description['wires']):
            leaving = sorted((wire for wire in ends if wire[0][0] == part),
                             key=lambda wire: -wire[0][1][1])
            for channel, (start, end, colour) in enumerate(reversed(leaving)):
                (x, y), turn = start[1], start[1][0] + FIRST_CHANNEL + CHANNEL * channel
                drawing.add(elm.Line().at((x, y)).to((turn, y)).color(colour))
                drawing.add(elm.Wire('|-').at((turn, y)).to(end[1]).color(colour))
        out.parent.mkdir(parents=True, exist_ok=True)
        drawing.save(str(out))


def _end(placed, reference: str):
    """Give (part, where its pin is) of a wire's end ``part.pin``."""
    part, _, pin = reference.partition('.')
    return part, getattr(placed[part], anchor_name(pin))


def main(argv=None) -> int:
    """Entry point: draw the description into the SVG."""
    parser = argparse.ArgumentParser(description=__doc__.split('\n\n')[0])
    parser.add_argument('--description', default=str(DESCRIPTION))
    parser.add_argument('--out', default=str(OUT))
    args = parser.parse_args(argv)
    description = yaml.safe_load(Path(args.description).read_text(encoding='utf-8'))
    draw(description, Path(args.out))
    print(f'wrote {args.out}')
    return 0


if __name__ == '__main__':
    sys.exit(main())
