"""Exports of captures and reconstructions to other tools' formats (``docs/exports.md``)."""
