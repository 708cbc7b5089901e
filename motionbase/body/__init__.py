"""motionbase.body"""
