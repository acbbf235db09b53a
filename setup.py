# Shim: cffi's setuptools integration (cffi_modules) has no pyproject.toml spelling.
from setuptools import setup

setup(cffi_modules=["bindings/build_wmr.py:ffibuilder", "bindings/build_plant.py:ffibuilder"])
