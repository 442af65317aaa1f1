"""Planning over a layout: station-to-station routes, routes from where a courier is, missions and start places."""
