"""What ``optimizer=`` selects beyond the generic searches: ViPTL, its paper preset, Direct Imitation and MBIL, and
their warm start."""
