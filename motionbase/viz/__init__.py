"""motionbase.viz"""
