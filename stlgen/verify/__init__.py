"""Verification of a run: the exact STL robustness of the true trajectory and the observer bound
(:mod:`~stlgen.verify.verdict`), the step-size guard and its certification (:mod:`~stlgen.verify.step_size`,
:mod:`~stlgen.verify.certify`) and the diagnosis of a funnel violation (:mod:`~stlgen.verify.diagnose`)."""
from stlgen.verify.verdict import Verification, verify

__all__ = ["Verification", "verify"]
