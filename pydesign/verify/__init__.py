"""Verification of emitted C: host build through cffi, bit-exact comparison with the
integer reference (check), Cortex-M cross-build and emulation (target)."""
