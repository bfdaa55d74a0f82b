"""Reading and writing point clouds and recordings (PCD, MCAP, poses tables)."""
