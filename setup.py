# Shim: cffi's setuptools integration (cffi_modules) has no pyproject.toml spelling.
from setuptools import setup

# The extensions are built against CPython's limited API (cffi does so by default: the
# modules are named *.abi3.so); the wheel says so in its tag, cp311-abi3, and installs
# on every CPython >= 3.11.
setup(cffi_modules=["bindings/build_wmr.py:ffibuilder", "bindings/build_host.py:plant_ffibuilder",
                    "bindings/build_host.py:hil_ffibuilder"],
      options={"bdist_wheel": {"py_limited_api": "cp311"}})
