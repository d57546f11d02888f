// A socktap application for the Vanetza interop test (tests/interop/vanetza.sh): decodes what
// arrives on one BTP port (DENM 2002, CPM 2009) with Vanetza's own asn1c decoders and prints
// one line per packet. Stock socktap only has a CAM application. On the DENM port it can also
// originate: with SOCKTAP_DENM_STATION set, a DENM (v1, EN 302 637-3) once a second as a
// GeoBroadcast over a 1 km circle around its position, built with Vanetza's asn1c types and
// sent through its own stack (signed when socktap runs with --security certs).
#ifndef ITS_DUMP_APPLICATION_HPP
#define ITS_DUMP_APPLICATION_HPP

#include "application.hpp"
#include <vanetza/common/clock.hpp>
#include <vanetza/common/position_provider.hpp>
#include <vanetza/common/runtime.hpp>
#include <cstdint>

class ItsDumpApplication : public Application
{
public:
    explicit ItsDumpApplication(uint16_t port);
    ItsDumpApplication(uint16_t port, vanetza::PositionProvider& positioning, vanetza::Runtime& runtime);
    PortType port() override;
    void indicate(const DataIndication&, UpPacketPtr) override;

private:
    void originate(vanetza::Clock::time_point);
    uint16_t port_;
    vanetza::PositionProvider* positioning_ = nullptr;
    vanetza::Runtime* runtime_ = nullptr;
    std::uint32_t station_id_ = 0;
    std::uint16_t sequence_ = 0;
};

#endif
