"""motionbase.eval"""
