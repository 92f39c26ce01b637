"""Running the cell from Python in place of launch: node processes and a blocking commander."""
