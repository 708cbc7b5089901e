"""motionbase.space"""
