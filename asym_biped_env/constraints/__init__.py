"""Virtual constraints: Bezier profiles, controlled variables, h_c and h_s (Sect. 3)."""
