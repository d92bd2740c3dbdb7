"""What only the notebooks use: widgets, the reference map of the exercises, and the studies behind the chapters' experiments. Production code never imports this layer."""
