"""The main job (`hapticsub demo`) and the quick benchmark (`hapticsub bench`)."""


def run_demo(args):
    """Run the offline main job; filled in as the core lands."""
    print('hapticsub demo: the core simulator is not built yet')
    return 0


def run_bench(args):
    """Time the haptic step; filled in as the core lands."""
    print('hapticsub bench: the core simulator is not built yet')
    return 0
