"""Movable cellular automata (MCA), many-body formulation, serial core.

See ``hpc_mca/mca/README.md`` for the data layout and the stage order, and
docs/theory.md#movable-cellular-automata for the equations.
"""
from .box import Box
from .fields import (AUTOMATON_FIELDS, CONTACT, LINKED, NEAR, PAIR_FIELDS, field_names)
from .materials import Material, MaterialTable
from .packing import Packing, block, make_packing
from .system import MCAError, MCASystem, sorted_state

__all__ = ["Box", "AUTOMATON_FIELDS", "PAIR_FIELDS", "LINKED", "CONTACT", "NEAR",
           "field_names", "Material", "MaterialTable", "Packing", "block", "make_packing",
           "MCAError", "MCASystem", "sorted_state"]
