"""Scheme ``tiny``: proportional go-to-slot formation of unicycles, shipped by a package of its
own and found through the entry points ``formation_ctrl.schemes`` (this, the vehicle side:
``controller``) and ``sim_world.schemes`` (:mod:`tiny_scheme.sim`, the simulator side).
"""

from __future__ import annotations

from formation_ctrl.schemes.contract import scheme_folder

SCHEME = scheme_folder(__name__, "tiny", spec_kind="body_offset",
                       description="proportional go-to-slot formation of unicycles (entry point)")
