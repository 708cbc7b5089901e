"""motionbase.track"""
