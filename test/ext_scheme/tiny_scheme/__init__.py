"""Scheme ``tiny``: proportional go-to-slot formation of unicycles, shipped by a package of its
own and found by formation_ctrl through the ``formation_ctrl.schemes`` entry point.

``controller`` is the vehicle side, ``world`` the simulator side (loaded lazily, by name).
"""

from __future__ import annotations

from formation_ctrl.schemes.contract import scheme_folder

SCHEME = scheme_folder(__name__, "tiny", spec_kind="body_offset",
                       summary="proportional go-to-slot formation of unicycles (entry point)")
