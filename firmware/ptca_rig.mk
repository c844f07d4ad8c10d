# arduino-mk settings, included from firmware/Makefile with the sketch directory as cwd.
ARDUINO_LIBS = Wire EEPROM
# Debian's core does not build with arduino-mk's default flags (WString.cpp: DECIMAL_DIG).
CXXFLAGS_STD = -std=gnu++17 -fno-threadsafe-statics -DDECIMAL_DIG=17
MONITOR_BAUDRATE = 500000
include /usr/share/arduino/Arduino.mk
