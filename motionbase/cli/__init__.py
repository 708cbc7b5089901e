"""motionbase.cli"""
