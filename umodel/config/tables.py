"""Print the key tables of docs/configuration.md from the schema (:mod:`umodel.config.keys`).

    python -m umodel.config.tables

Each table comes with its ``<!-- keys: ... -->`` markers, ready to paste;
``tests/test_config_keys.py`` fails while the page and the schema differ.
"""

from __future__ import annotations

from .keys import markdown_tables


def main() -> None:
    for marker, table in markdown_tables().items():
        print(f"<!-- keys: {marker} -->\n{table}\n<!-- /keys -->\n")


if __name__ == "__main__":
    main()
