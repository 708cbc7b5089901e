"""motionbase.match"""
