"""stlgen: a symbolic code-generating controller compiler for multi-agent systems under STL specifications.

Implements Zaccherini, Liu & Dimarogonas, "Observer-based Control of Multi-agent Systems under STL
Specifications": the decentralized k-hop Prescribed Performance State Observer, the robustness tightening by
its guaranteed error bounds, and the decentralized funnel controller, compiled to per-agent embedded C.
"""
__version__ = "0.1.0"
