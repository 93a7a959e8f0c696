"""Airframe-aware analysis of links: the paper's guarantees with the fitted autopilot loops.

airframes (what each autopilot's closed loop is made of), closed_loop (the loops,
vectorised over many vehicles), streams (entries into a link flown by a loop), certify
(lambda, H overshoot, verdict, margins and capacity per airframe), design (``skylane link
design``: the protocol's free parameters searched for a tube).
"""
