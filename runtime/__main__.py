"""``python -m runtime`` is the ``fleet`` command; the ``fleet`` console script enters here too."""

from __future__ import annotations


def main() -> None:
    """Set the process up (before numpy is imported), then run the command line."""
    from runtime.startup import process_defaults

    process_defaults()
    from runtime.cli import entry

    entry()


if __name__ == "__main__":
    main()
