"""Runnable cases (installed as ``warp_lsmps.cases``); see CASES.md. Populated from issue #3 on."""
