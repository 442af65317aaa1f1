"""Pictures: matplotlib plots, layout drawings, replays of recordings, and the documentation's figures."""
