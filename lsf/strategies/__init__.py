"""One module per learning strategy: scratch, accel, freeing, planning, hierarchy."""
