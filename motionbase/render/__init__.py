"""motionbase.render"""
