"""What every TunnelNav package shares: the error family, parameter sets, geometry, throttled
warnings and the node support."""
