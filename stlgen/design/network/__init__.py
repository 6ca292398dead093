"""The design for a network (docs/network.md): the information age, the senders' speed bounds, the margins of the
derived bounds (T) and (O), the longest period they hold at, and the verdict (no network is certified while the
dominance half (D) is not derived)."""
from stlgen.design.network.verdict import NetworkDesign, network_design

__all__ = ["NetworkDesign", "network_design"]
