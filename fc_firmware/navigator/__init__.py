"""The navigator: the plans a ground station uploads (mission, fence, rally) and, later, what
the vehicle does with them.

Positions are WGS-84 latitude and longitude in degrees × 1e7 (int, as MISSION_ITEM_INT carries
them) and altitude in m (AMSL for frames 0/5, above home for 3/6).  Pure: no clock, no socket.
"""
from fc_firmware.navigator.plan import (FENCE, MAX_ITEMS, MISSION, PLAN_TYPES, RALLY, Item, Plan, PlanSet,
                                        PlanError, check_item)

__all__ = ["FENCE", "MAX_ITEMS", "MISSION", "PLAN_TYPES", "RALLY", "Item", "Plan", "PlanSet", "PlanError",
           "check_item"]
