"""The car's MicroPython firmware; `main.py` is copied to the ESP8266 as is."""
