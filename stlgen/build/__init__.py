"""Building the generated C: gcc and a cffi extension module (:mod:`~stlgen.build.compile`) in a content-addressed,
sealed cache (:mod:`~stlgen.build.cache`)."""
from stlgen.build.compile import BuiltModule, build

__all__ = ["BuiltModule", "build"]
