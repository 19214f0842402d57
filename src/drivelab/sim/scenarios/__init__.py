"""The scenario suite: one module per ability (TEX-Drive Table 2's five abilities)."""
