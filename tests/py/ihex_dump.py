"""Reads an Intel HEX file with the `intelhex` package (a foreign peer of modrob's writer).

usage: python3 ihex_dump.py FILE.hex OUT.bin
Writes the bytes from the lowest to the highest address (gaps 0xFF) to OUT.bin and prints JSON:
{"min": lowest address, "max": highest address, "segments": [[start, end), ...],
 "start": entry point (EIP of a start linear address record) or null}.
"""

import json
import sys

from intelhex import IntelHex


def main() -> None:
    src, out = sys.argv[1], sys.argv[2]
    ih = IntelHex(src)
    ih.padding = 0xFF
    lo, hi = ih.minaddr(), ih.maxaddr()
    with open(out, "wb") as f:
        f.write(ih.tobinstr(start=lo, end=hi))
    start = ih.start_addr.get("EIP") if ih.start_addr else None
    print(json.dumps({"min": lo, "max": hi, "segments": ih.segments(), "start": start}))


if __name__ == "__main__":
    main()
