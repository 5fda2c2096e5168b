"""Regenerate protocols/dialect/eha.py from eha.xml with pymavlink's own mavgen.

    python -m protocols.dialect.generate          # rewrite eha.py
    python -m protocols.dialect.generate --check  # exit 1 when eha.py is stale

eha.xml includes common.xml, which mavgen looks up beside it: the XML is generated in a
temporary folder holding pymavlink's copies of common.xml and what that includes, so the
generated module is tied to the pymavlink the constraints file pins.
"""

from __future__ import annotations

import argparse
import contextlib
import io
import shutil
import sys
import tempfile
from pathlib import Path

from protocols.dialect import MODULE, XML


def generate() -> str:
    """The module's source as mavgen writes it today."""
    import pymavlink
    from pymavlink.generator import mavgen, mavparse

    defs = Path(pymavlink.__file__).parent / "dialects" / "v20"
    with tempfile.TemporaryDirectory() as tmp:
        t = Path(tmp)
        for xml in defs.glob("*.xml"):
            shutil.copy(xml, t / xml.name)
        shutil.copy(XML, t / XML.name)
        opts = mavgen.Opts(str(t / "eha"), wire_protocol=mavparse.PROTOCOL_2_0, language="Python3", validate=False)
        with contextlib.redirect_stdout(io.StringIO()):
            if not mavgen.mavgen(opts, [str(t / XML.name)]):
                raise RuntimeError(f"mavgen failed on {XML}")
        return (t / "eha.py").read_text().replace(f"{t}/", "")


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(prog="python -m protocols.dialect.generate", description=__doc__,
                                     formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--check", action="store_true", help="only compare; exit 1 when eha.py differs")
    args = parser.parse_args(argv)
    source = generate()
    if args.check:
        if not MODULE.exists() or MODULE.read_text() != source:
            print(f"{MODULE} is stale: run python -m protocols.dialect.generate", file=sys.stderr)
            return 1
        return 0
    MODULE.write_text(source)
    print(f"wrote {MODULE}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
