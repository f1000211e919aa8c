"""Cache entries holding Python objects, so several output ports share one computation per context."""

from __future__ import annotations

from pydrake.common.value import AbstractValue
from pydrake.systems.framework import CacheEntry, LeafSystem, ValueProducer


def declare_object_cache(system: LeafSystem, description: str, make, calc, prerequisites) -> CacheEntry:
    """Declares a cache entry whose value is `make()`, filled by `calc(context, value)`.

    `prerequisites`: the set of DependencyTickets the computation reads; `entry.Eval(context)` returns
    the (possibly cached) value.
    """
    def fill(context, abstract_value):
        calc(context, abstract_value.get_mutable_value())

    return system.DeclareCacheEntry(
        description=description,
        value_producer=ValueProducer(allocate=AbstractValue.Make(make()).Clone, calc=fill),
        prerequisites_of_calc=prerequisites)


def declare_cached_vector_output(system: LeafSystem, name: str, size: int, entry: CacheEntry, attribute: str):
    """Declares vector output `name` that copies `attribute` of the object cached in `entry`."""
    def calc(context, output):
        output.SetFromVector(getattr(entry.Eval(context), attribute))

    return system.DeclareVectorOutputPort(name, size, calc)
