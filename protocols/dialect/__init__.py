"""The bench's MAVLink dialect: eha.xml (common.xml plus EHA_TELEMETRY and EHA_EVENT) and the module mavgen made of it.

`eha.py` is generated and committed; `python -m protocols.dialect.generate` remakes it and a test
fails when it is stale."""

from pathlib import Path

XML = Path(__file__).with_name("eha.xml")
MODULE = Path(__file__).with_name("eha.py")
