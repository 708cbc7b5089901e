"""motionbase.vision"""
