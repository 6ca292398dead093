"""The boards a firmware project is generated for (``stlgen generate --firmware DIR --board NAME``): the CPU,
the memory map of the linker script, the SysTick clock and the console of each.

``mps2-an386``: Arm's MPS2 board with the AN386 FPGA image, a Cortex-M4F, which ``qemu-system-arm -M mps2-an386``
models: 4 MB of code memory at 0, 4 MB of RAM at 0x20000000, a 25 MHz core clock, UART0 and semihosting.
``generic-cortex-m4f``: any Cortex-M4F (an STM32F4-like map: 1 MB flash at 0x08000000, 128 kB RAM at
0x20000000, 168 MHz): core peripherals only (SysTick, DWT); the console is semihosting with a debugger attached.
"""
from __future__ import annotations

from dataclasses import dataclass

from stlgen.errors import SpecError


@dataclass(frozen=True)
class Board:
    """One target board."""

    name: str
    title: str
    cpu: tuple[str, ...]
    flash_origin: str
    flash_size: str
    ram_origin: str
    ram_size: str
    core_hz: int
    console: str
    semihosting: bool
    qemu_machine: str | None

    @property
    def c_name(self) -> str:
        return self.name.replace("-", "_")

    def reload(self, period: float) -> int:
        """SysTick reload for one control period; refused when it does not fit SysTick's 24 bits."""
        reload = int(round(period * self.core_hz)) - 1
        if not 0 < reload <= 0xFFFFFF:
            raise SpecError(f"control period {period:g} s is {reload + 1} cycles of the {self.core_hz:g} Hz SysTick "
                            f"clock of board {self.name}; SysTick counts 2 .. 2^24 cycles")
        return reload


M4F = ("-mcpu=cortex-m4", "-mthumb", "-mfloat-abi=hard", "-mfpu=fpv4-sp-d16")
BOARDS = {
    "mps2-an386": Board("mps2-an386", "MPS2 AN386 (Cortex-M4F)", M4F, "0x00000000", "4M", "0x20000000", "4M",
                        25_000_000, "UART0 and semihosting", True, "mps2-an386"),
    "generic-cortex-m4f": Board("generic-cortex-m4f", "a generic Cortex-M4F", M4F, "0x08000000", "1M",
                                "0x20000000", "128K", 168_000_000, "semihosting (STLGEN_SEMIHOSTING=1)", False, None),
}


def board(name: str) -> Board:
    if name not in BOARDS:
        raise SpecError(f"unknown board {name!r} (choose one of: {', '.join(BOARDS)})")
    return BOARDS[name]
