"""motionbase.mocap"""
