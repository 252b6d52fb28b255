"""Command-line tools of aprmpc."""
