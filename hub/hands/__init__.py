"""The built-in kinds of hand: what each is to the hub, one module per hand.

:mod:`inhand.hub.gripper.hand` holds the :class:`~inhand.hub.gripper.hand.Hand` interface and the
table (:func:`~inhand.hub.gripper.hand.get_hand`); :mod:`inhand.hub.hands.m2` (the Yale OpenHand
M2, seed 000) and :mod:`inhand.hub.hands.gr2` (the GR2, seed 001) are the built-in hands: each
holds its config table, class map, driver plans, regions and defaults. Their digital twins are
in :mod:`inhand.twin.m2_plant` and :mod:`inhand.twin.gr2_plant`.
"""
