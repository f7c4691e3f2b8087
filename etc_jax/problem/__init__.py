"""What is simulated (scenarios, graphs, topologies, dynamics, channels): may import only core and execution."""
