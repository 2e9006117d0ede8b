"""The documented controller keys are the schema's (umodel.config.keys): one source."""

import re
from pathlib import Path

from umodel.config.keys import IMC_KEYS, markdown_table
from umodel.config.run import _imc_keys

DOC = Path(__file__).resolve().parents[1] / "docs" / "configuration.md"


def test_docs_key_table_is_the_schema():
    text = DOC.read_text()
    block = re.search(r"<!-- keys: controller -->\n(.*?)\n<!-- /keys -->", text, re.S)
    assert block, "docs/configuration.md lost its generated key table"
    assert block.group(1).strip() == markdown_table().strip()


def test_the_reader_accepts_exactly_the_schema_keys():
    assert _imc_keys() == {"type", *IMC_KEYS}
