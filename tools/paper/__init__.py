"""The paper's analyses: `absim paper` (figures 1-8, Proposition 1) and `absim slip-table` (figure 3's table)."""
