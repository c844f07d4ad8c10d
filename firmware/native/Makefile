# Host build of the frame codec (ptca_frame.h) for the byte-for-byte test against actuator/protocol.py.
CC ?= gcc
CFLAGS ?= -std=c99 -O2 -Wall -Wextra -Werror -pedantic
ptca_codec: ptca_codec.c ../ptca_rig/ptca_frame.h
	$(CC) $(CFLAGS) -o $@ ptca_codec.c
clean:
	rm -f ptca_codec
