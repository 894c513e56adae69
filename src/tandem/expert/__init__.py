"""The privileged expert planner that generates demonstrations."""
