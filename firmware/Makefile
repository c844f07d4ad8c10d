# AVR build of ptca_rig with Debian's arduino-mk.
#   apt-get install -y arduino-mk arduino-core-avr gcc-avr avr-libc
#   make                      # Uno -> build-uno/ptca_rig.hex
#   make BOARD_TAG=mega BOARD_SUB=atmega2560
#   make upload MONITOR_PORT=/dev/ttyACM0
# The sketch lives in ptca_rig/; arduino-mk builds the directory it is run from, so this
# Makefile re-enters that directory with the shared settings.
BOARD_TAG ?= uno
BOARD_SUB ?=
OBJDIR ?= $(CURDIR)/build-$(BOARD_TAG)$(if $(BOARD_SUB),-$(BOARD_SUB))

.PHONY: all upload clean native
all upload clean:
	$(MAKE) -C ptca_rig -f $(CURDIR)/ptca_rig.mk BOARD_TAG=$(BOARD_TAG) BOARD_SUB=$(BOARD_SUB) OBJDIR=$(OBJDIR) $@

native:
	$(MAKE) -C native
