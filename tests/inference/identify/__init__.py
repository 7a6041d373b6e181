"""Tests of pyactuator.inference.identify (a package, so that its conftest is not imported as ``conftest``)."""
