"""The real-time runtime: the agent process (asyncio + Zenoh + its protocol node), its control thread and plant, the
launcher and the child-process supervision shared with the benchmarks."""
